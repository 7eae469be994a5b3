"""Reading the JSON files the project wrote (manifests, indexes, calibration, run markers) as if
anyone could have written them: bounded in size, every parse failure one clear error.

``json.loads`` alone raises ``RecursionError`` on deep nesting (``"[" * 100000``), ``ValueError``
on an integer longer than Python converts (4300 digits), ``UnicodeDecodeError`` on bad bytes,
and reads a file of any size into memory. :func:`read_json` turns each of those into the
caller's error type, naming the file and the problem, after checking the size first.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_MAX_JSON_BYTES", "read_json"]

#: the default size bound: the project's JSON files are kB (a replay index: a few MB at most)
DEFAULT_MAX_JSON_BYTES = 64 << 20


def read_json(
    path: str | os.PathLike,
    *,
    max_bytes: int = DEFAULT_MAX_JSON_BYTES,
    what: str = "JSON file",
    error: type[Exception] = ValueError,
) -> Any:
    """The parsed content of the JSON file ``path``, or ``error`` naming why not.

    Args:
        path: the file.

    Keyword Args:
        max_bytes: a larger file is refused before it is read.
        what: what the file is, for the message (``"camera calibration"``).
        error: the exception type raised (a ``FileNotFoundError`` for a missing file is raised
            as it is).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = Path(tempfile.mkdtemp()) / "deep.json"
        >>> _ = p.write_text("[" * 100000)
        >>> try:
        ...     read_json(p, what="manifest")
        ... except ValueError as err:
        ...     print(str(err).split(" (")[0].split("/")[-1])
        deep.json is not a valid manifest
    """
    path = Path(path)
    size = path.stat().st_size
    if size > max_bytes:
        raise error(f"{path} is {size} bytes, more than a {what} can be ({max_bytes}); it is "
                    "corrupted or not the file it should be.")
    try:
        with path.open("rb") as f:
            raw = f.read(max_bytes + 1)
        if len(raw) > max_bytes:  # it grew while we read
            raise ValueError(f"more than {max_bytes} bytes")
        return json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
        # ValueError: not JSON, or an integer longer than Python converts; RecursionError:
        # nesting deeper than the parser's stack
        why = " ".join(str(err).split())[:120]
        raise error(f"{path} is not a valid {what} ({type(err).__name__}: {why}); "
                    "it is corrupted or not the file it should be.") from err

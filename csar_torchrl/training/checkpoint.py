"""Atomic, checksummed checkpoints and RNG-state capture.

``save_checkpoint`` writes a temporary file in the target folder, fsyncs it, then ``os.replace``s
it over the target (and fsyncs the folder): a crash leaves the old checkpoint or the new one,
never a torn file. ``load_checkpoint`` uses ``torch.load(weights_only=True)``, so a checkpoint can
hold tensors, numbers, strings, lists, tuples and dicts only (no pickled objects); RNG states are
stored as tensors for that reason.

Integrity: torch's zip format does not notice a flipped bit in tensor data (it loads silently
wrong), so every checkpoint stores the sha256 of its content (:func:`content_sha256`, over keys,
tensor dtypes, shapes and bytes) and ``load_checkpoint`` recomputes and compares it. Folders of
files (replay dumps) are covered by :func:`file_digests` / :func:`verify_file_digests`.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from csar_torchrl.atomic_io import atomic_write

__all__ = [
    "CheckpointError",
    "content_sha256",
    "file_digests",
    "verify_file_digests",
    "save_checkpoint",
    "load_checkpoint",
    "capture_rng_state",
    "restore_rng_state",
    "save_agent_checkpoint",
    "load_agent_checkpoint",
]

FORMAT_VERSION = 2  # 2: content sha256 stored and verified; 1 (no checksum) is still read
_MAGIC = "csar_torchrl-checkpoint"
_SHA = "__sha256__"
_RESERVED = ("__magic__", "__format_version__", _SHA)


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupted, or does not match what loads it."""


def _feed(h: Any, obj: Any) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().to("cpu").contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        if t.numel():
            h.update(memoryview(t.reshape(-1).view(torch.uint8).numpy()))
    elif isinstance(obj, Mapping):
        h.update(f"D{len(obj)}".encode())
        for key in sorted(obj, key=lambda k: (type(k).__name__, repr(k))):
            _feed(h, key)
            _feed(h, obj[key])
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)}".encode())
        for value in obj:
            _feed(h, value)
    else:
        h.update(f"S{type(obj).__name__}:{obj!r};".encode())


def content_sha256(obj: Any) -> str:
    """sha256 of a nested structure of dicts, lists, tuples, tensors and plain values.

    Tensors count by dtype, shape and bytes (not by storage or stride), dict entries by key, so
    the digest of a checkpoint's content is the same before saving and after loading.

    Examples:
        >>> import torch
        >>> a = content_sha256({"w": torch.zeros(3), "step": 5})
        >>> a == content_sha256({"step": 5, "w": torch.zeros(3)})
        True
        >>> a == content_sha256({"w": torch.tensor([0.0, 0.0, 1e-45]), "step": 5})
        False
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_digests(folder: str | os.PathLike, *, exclude: tuple[str, ...] = ()) -> dict[str, str]:
    """sha256 of every file below ``folder``, keyed by its relative POSIX path.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> d = Path(tempfile.mkdtemp()); _ = (d / "a.bin").write_bytes(b"abc")
        >>> file_digests(d)["a.bin"][:12]
        'ba7816bf8f01'
    """
    folder = Path(folder)
    return {p.relative_to(folder).as_posix(): _file_sha256(p)
            for p in sorted(folder.rglob("*"))
            if p.is_file() and p.relative_to(folder).as_posix() not in exclude}


def _first_symlink(folder: Path, rel: str) -> Path | None:
    """The first symbolic link on the way from ``folder`` to ``folder / rel``, if any."""
    p = folder
    for part in Path(rel).parts:
        p = p / part
        if p.is_symlink():
            return p
    return None


def verify_file_digests(folder: str | os.PathLike, expected: Mapping[str, str]) -> None:
    """Checks that every file listed in ``expected`` exists below ``folder`` with that sha256.

    Files not listed are ignored (nothing reads them).

    Raises:
        CheckpointError: naming the first missing or changed file.
    """
    folder = Path(folder)
    if not isinstance(expected, Mapping):
        raise CheckpointError(f"the file checksums of {folder} are malformed; the checkpoint is "
                              "corrupted.")
    for rel, digest in sorted(expected.items()):
        path = folder / rel
        if not isinstance(rel, str) or os.path.isabs(rel) or ".." in Path(rel).parts:
            raise CheckpointError(f"the checksum list of {folder} names {rel!r}, a path outside "
                                  "the checkpoint; the checkpoint is corrupted or tampered with.")
        linked = _first_symlink(folder, rel)
        if linked is not None:
            raise CheckpointError(
                f"checkpoint file {path} is reached through the symbolic link {linked} (to "
                f"{os.path.realpath(linked)}); a checkpoint is read only from its own files. "
                "Copy the file in or resume from another checkpoint."
            )
        if not path.is_file():
            raise CheckpointError(f"checkpoint file {path} is missing (its checksum is listed): "
                                  "the checkpoint is incomplete — resume from another one.")
        got = _file_sha256(path)
        if got != digest:
            raise CheckpointError(
                f"checkpoint file {path} failed its sha256 check (stored {str(digest)[:16]}..., "
                f"now {got[:16]}...): it was corrupted (bit flip, truncation, partial copy) or "
                "changed after saving — resume from another checkpoint or delete this one."
            )


def save_checkpoint(path: str | os.PathLike, obj: dict[str, Any]) -> Path:
    """Atomically saves ``obj`` (a dict of tensors / plain data) to ``path``.

    Examples:
        >>> import tempfile, torch
        >>> from csar_torchrl.training import load_checkpoint, save_checkpoint
        >>> path = save_checkpoint(tempfile.mkdtemp() + "/ckpt.pt", {"w": torch.ones(2)})
        >>> load_checkpoint(path)["w"]
        tensor([1., 1.])
    """
    if not isinstance(obj, dict):
        raise CheckpointError(f"save_checkpoint expects a dict, got {type(obj).__name__}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    bad = [k for k in obj if k in _RESERVED]
    if bad:
        raise CheckpointError(f"checkpoint keys {bad} are reserved; rename them.")
    payload = {"__magic__": _MAGIC, "__format_version__": FORMAT_VERSION,
               _SHA: content_sha256(obj), **obj}
    return atomic_write(path, lambda f: torch.save(payload, f))


def load_checkpoint(
    path: str | os.PathLike, *, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Loads a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    The stored content sha256 is verified (format version 2; version-1 files, which carry
    none, are read unchecked).

    Raises:
        CheckpointError: the file is missing, unreadable / corrupted (including a content that
            no longer matches its sha256), or not a csar_torchrl checkpoint of a supported format
            version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"no checkpoint at {path}; check the path, or start without resume."
        )
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises several types for torn / foreign files
        raise CheckpointError(
            f"checkpoint {path} is corrupted or not loadable with weights_only=True "
            f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}); delete it "
            "or resume from another checkpoint."
        ) from err
    if not isinstance(obj, dict) or obj.get("__magic__") != _MAGIC:
        raise CheckpointError(
            f"{path} is not a csar_torchrl checkpoint (no marker); pass a file written by "
            "save_checkpoint."
        )
    version = obj.get("__format_version__")
    if version not in (1, FORMAT_VERSION):
        raise CheckpointError(
            f"checkpoint {path} has format version {version}, this code reads versions 1 and "
            f"{FORMAT_VERSION}; use the matching csar_torchrl version."
        )
    content = {k: v for k, v in obj.items() if k not in _RESERVED}
    if version == FORMAT_VERSION:
        stored, got = obj.get(_SHA), content_sha256(content)
        if stored != got:
            raise CheckpointError(
                f"checkpoint {path} failed its sha256 check (stored {str(stored)[:16]}..., "
                f"content {got[:16]}...): the file is corrupted (bit flip, partial overwrite); "
                "resume from another checkpoint or delete it."
            )
    return content


def capture_rng_state() -> dict[str, Any]:
    """Python, NumPy and torch (CPU and CUDA) RNG states, as weights_only-loadable data."""
    py_version, py_state, py_gauss = random.getstate()
    np_state = np.random.get_state()
    state = {
        "python": {
            "version": py_version,
            "state": torch.tensor(py_state, dtype=torch.int64),
            "gauss": py_gauss,
        },
        "numpy": {
            "name": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Restores what :func:`capture_rng_state` captured."""
    try:
        py = state["python"]
        random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss"]))
        npst = state["numpy"]
        np.random.set_state(
            (
                npst["name"],
                npst["keys"].numpy().astype(np.uint32),
                npst["pos"],
                npst["has_gauss"],
                npst["cached_gaussian"],
            )
        )
        torch.set_rng_state(state["torch"])
    except (KeyError, TypeError, AttributeError) as err:
        raise CheckpointError(
            f"RNG state is malformed ({err!r}); pass the dict returned by capture_rng_state()."
        ) from err
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_agent_checkpoint(
    folder: str | os.PathLike, agent: Any, *, extra: dict[str, Any] | None = None,
    include_replay: bool = True,
) -> Path:
    """Saves an agent (``state_dict()`` + replay dump) with the RNG states into ``folder``.

    Layout: ``folder/state.pt`` (agent state, RNG, ``extra``, the sha256 of every replay file)
    and ``folder/replay-<step>/`` (pickle-free, see :func:`csar_torchrl.data.dump_replay_atomic`).
    The replay is dumped first into a fresh folder, then ``state.pt`` (naming that folder) is
    written atomically, then older replay folders are removed: after a crash at any point
    ``state.pt`` and the replay it names belong together.

    Examples:
        >>> import tempfile
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet
        >>> from csar_torchrl.training import PixelDQNAgent, save_agent_checkpoint
        >>> agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=16),
        ...                       action_spec=Categorical(256))
        >>> path = save_agent_checkpoint(tempfile.mkdtemp(), agent, extra={"episode": 3})
        >>> path.name
        'state.pt'
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    replay_name = None
    if include_replay:
        replay_name = f"replay-{int(agent.step):08d}"
        agent.dump_replay(folder / replay_name)
    path = save_checkpoint(
        folder / "state.pt",
        {"agent": agent.state_dict(), "rng": capture_rng_state(), "extra": extra or {},
         "replay": replay_name,
         "replay_sha256": file_digests(folder / replay_name) if replay_name else {}},
    )
    for old in folder.glob("replay-*"):
        if old.name != replay_name and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    return path


def load_agent_checkpoint(
    folder: str | os.PathLike, agent: Any, *, restore_rng: bool = True
) -> dict[str, Any]:
    """Loads what :func:`save_agent_checkpoint` wrote into ``agent`` (in place).

    Returns:
        the ``extra`` dict saved with it.

    Nothing is unpickled (``state.pt`` with ``weights_only=True``, the replay from raw bytes and
    JSON), and every file is checked against its sha256 before it is used.

    Raises:
        CheckpointError: missing / corrupted files, or a checkpoint of another agent config.
    """
    folder = Path(folder)
    state = load_checkpoint(folder / "state.pt")
    for key in ("agent", "rng", "extra"):
        if key not in state:
            raise CheckpointError(
                f"{folder / 'state.pt'} lacks {key!r}: not written by save_agent_checkpoint."
            )
    replay = state.get("replay")
    if replay:
        if not isinstance(replay, str) or Path(replay).name != replay:
            raise CheckpointError(f"{folder / 'state.pt'} names the replay folder {replay!r}, "
                                  "not a folder inside the checkpoint; it is corrupted.")
        digests = state.get("replay_sha256")
        if not digests:
            raise CheckpointError(f"{folder / 'state.pt'} carries no checksums of its replay "
                                  f"{replay}/ (written by an older csar_torchrl); start anew.")
        verify_file_digests(folder / replay, digests)
    agent.load_state_dict(state["agent"])
    if replay:
        agent.load_replay(folder / replay)
    if restore_rng:
        restore_rng_state(state["rng"])
    return state["extra"]

"""The static check that a module exchanges nothing as a pickle between ranks.

Used by tests/consensus/test_store.py for the consensus modules that talk to peers.
"""

from __future__ import annotations

import ast
from pathlib import Path

# torch.distributed's collectives that pickle their payload (and unpickle the peers')
PICKLING = {"all_gather_object", "broadcast_object_list", "gather_object",
            "scatter_object_list", "send_object_list", "recv_object_list"}
PRIVATE = {"_get_default_store", "distributed_c10d"}  # private torch.distributed APIs


def forbidden_attributes(path: Path) -> set[str]:
    """The names of :data:`PICKLING` or :data:`PRIVATE` that ``path`` uses as attributes."""
    tree = ast.parse(Path(path).read_text())
    used = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    return used & (PICKLING | PRIVATE)

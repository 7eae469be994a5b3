"""Launching test subprocesses on 127.0.0.1: a free port and a clean child environment.

Shared by the tests that start real ranks (tests/consensus/test_store.py,
tests/consensus/test_distributed.py, tests/recipes/test_csar_distributed.py).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# What a parent rank or torchrun leaves in the environment; a child must not inherit it.
_LAUNCH_VARS = ("TORCHELASTIC_", "RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_env(*, strip: tuple[str, ...] = (), **set_vars: str) -> dict[str, str]:
    """``os.environ`` less the launch variables and the ``strip`` prefixes, the repo on
    ``PYTHONPATH``, then ``set_vars`` set."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(_LAUNCH_VARS + strip)}
    env["PYTHONPATH"] = f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
    env.update(set_vars)
    return env

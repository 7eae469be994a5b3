"""Replay buffers for pixel-wise DQN transitions.

Transitions are stored compactly: colour heightmaps stay uint8, depth heightmaps are stored as
float16 (about 0.02 mm resolution at 5 cm, 0.25 mm at 0.5 m), the action as int64, the action mask
as bool; only the keys the loss needs are kept. ``sample()`` gives float32 depth back.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    TensorDictReplayBuffer,
)

from csar_torchrl.atomic_io import fsync_dir

__all__ = [
    "EMPTY_MARKER",
    "TRANSITION_KEYS",
    "compact_transition",
    "expand_transition",
    "make_replay_buffer",
    "dump_replay_atomic",
]

OBS_KEYS = ("color_heightmap", "depth_heightmap", "action_mask")
DONE_KEYS = ("reward", "done", "terminated")
TRANSITION_KEYS = (
    *OBS_KEYS,
    "action",
    *[("next", k) for k in OBS_KEYS],
    *[("next", k) for k in DONE_KEYS],
)
_DEPTH_KEYS = ("depth_heightmap", ("next", "depth_heightmap"))
EMPTY_MARKER = "EMPTY"


def compact_transition(td: TensorDictBase) -> TensorDictBase:
    """Keeps the keys the DQN loss needs and casts depth to float16 (colour stays uint8).

    Raises:
        ValueError: when a required key is missing.
    """
    required = ("color_heightmap", "depth_heightmap", "action", ("next", "reward"),
                ("next", "done"), ("next", "color_heightmap"), ("next", "depth_heightmap"))
    keys = set(td.keys(True, True))
    missing = [k for k in required if k not in keys]
    if missing:
        raise ValueError(
            f"transition lacks {missing}; add() expects one env transition as returned by "
            "env.step(policy(td)) (with a 'next' sub-tensordict)."
        )
    out = td.select(*[k for k in TRANSITION_KEYS if k in keys]).clone()
    if ("next", "terminated") not in keys:
        out["next", "terminated"] = out["next", "done"].clone()
    for key in _DEPTH_KEYS:
        out[key] = out[key].to(torch.float16)
    if out["color_heightmap"].dtype != torch.uint8:
        raise ValueError(
            "color_heightmap must be uint8 [3, H, W] (the env contract); got "
            f"{out['color_heightmap'].dtype}."
        )
    out["action"] = out["action"].to(torch.int64)
    return out


def expand_transition(td: TensorDictBase) -> TensorDictBase:
    """Inverse of the compaction for the loss: depth back to float32 (in place, returns td)."""
    for key in _DEPTH_KEYS:
        if key in td.keys(True, True):
            td[key] = td[key].to(torch.float32)
    return td


def make_replay_buffer(
    *,
    capacity: int,
    batch_size: int,
    prioritized: bool = True,
    alpha: float = 0.6,
    beta: float = 0.4,
    storage: str = "tensor",
    storage_dir: str | os.PathLike | None = None,
    device: str | torch.device = "cpu",
) -> TensorDictReplayBuffer:
    """A TorchRL ``TensorDictReplayBuffer`` for pixel DQN transitions.

    Keyword Args:
        capacity (int): number of transitions kept (FIFO).
        batch_size (int): default sample size.
        prioritized (bool): TD-error prioritised sampling (``PrioritizedSampler``, priority key
            ``"td_error"`` written by ``DQNLoss``); uniform sampling otherwise.
        alpha, beta (float): prioritisation exponent and importance-sampling exponent.
        storage (str): ``"tensor"`` (``LazyTensorStorage``, in memory) or ``"memmap"``
            (``LazyMemmapStorage`` on disk, in ``storage_dir``).
        storage_dir (path, optional): memmap folder (a temporary one when ``None``).
        device: storage device.

    Examples:
        >>> from csar_torchrl.data import make_replay_buffer
        >>> rb = make_replay_buffer(capacity=100, batch_size=8)
        >>> len(rb)
        0
    """
    if capacity < 1 or batch_size < 1:
        raise ValueError(f"capacity and batch_size must be >= 1, got {capacity}, {batch_size}.")
    if storage == "tensor":
        store = LazyTensorStorage(capacity, device=device)
    elif storage == "memmap":
        if storage_dir is not None:
            Path(storage_dir).mkdir(parents=True, exist_ok=True)
        store = LazyMemmapStorage(
            capacity, scratch_dir=storage_dir, device=device, existsok=True
        )
    else:
        raise ValueError(f"storage must be 'tensor' or 'memmap', got {storage!r}.")
    sampler = (
        PrioritizedSampler(max_capacity=capacity, alpha=alpha, beta=beta)
        if prioritized
        else RandomSampler()
    )
    return TensorDictReplayBuffer(
        storage=store,
        sampler=sampler,
        batch_size=batch_size,
        priority_key="td_error",
    )


def dump_replay_atomic(buffer: TensorDictReplayBuffer, path: str | os.PathLike) -> None:
    """``buffer.dumps`` into a temporary sibling folder, then renames it over ``path``.

    A crash leaves either the old dump or the new one at ``path``, never a half-written one
    (the old one is moved aside, the new one renamed in, then the old one removed). An empty
    buffer is written as a folder holding only an ``EMPTY`` marker file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        if len(buffer) == 0:  # TorchRL cannot dump a storage that was never written to
            (tmp / EMPTY_MARKER).write_text("empty replay buffer\n")
        else:
            buffer.dumps(tmp)
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(path.parent)

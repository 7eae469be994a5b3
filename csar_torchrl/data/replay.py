"""Replay buffers for pixel-wise DQN transitions.

Transitions are stored compactly by the buffer's own ``transform=`` (TorchRL applies its inverse
on ``add``): colour heightmaps stay uint8, depth heightmaps are stored as float16 (about 0.02 mm
resolution at 5 cm, 0.25 mm at 0.5 m), the action as int64, the action mask as bool; only the
keys the loss needs are kept. ``sample()`` and ``rb[index]`` give float32 depth back.
"""

from __future__ import annotations

import os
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
from torchrl.envs.transforms import Compose, DTypeCastTransform, Transform

__all__ = [
    "TRANSITION_KEYS",
    "CompactTransition",
    "transition_transform",
    "make_replay_buffer",
]

OBS_KEYS = ("color_heightmap", "depth_heightmap", "action_mask")
DONE_KEYS = ("reward", "done", "terminated")
TRANSITION_KEYS = (
    *OBS_KEYS,
    "reward_map",  # the sim's ground-truth reward of every pick in the state (optional)
    "action",
    *[("next", k) for k in OBS_KEYS],
    *[("next", k) for k in DONE_KEYS],
)
_DEPTH_KEYS = ("depth_heightmap", ("next", "depth_heightmap"))
_REQUIRED = ("color_heightmap", "depth_heightmap", "action", ("next", "reward"), ("next", "done"),
             ("next", "color_heightmap"), ("next", "depth_heightmap"))


class CompactTransition(Transform):
    """Replay transform half that checks an added transition and keeps the loss's keys only.

    On ``add``/``extend`` (TorchRL calls ``transform.inv``) it refuses transitions without the
    keys the DQN loss reads, keeps :data:`TRANSITION_KEYS`, sets ``("next", "terminated")`` from
    ``"done"`` when the env has no termination flag, checks the colour dtype and stores the
    action as int64. Sampling passes data through unchanged. :func:`transition_transform` pairs
    it with TorchRL's ``DTypeCastTransform`` for the depth maps.
    """

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[])

    # no in_keys: TorchRL's default forward (sampling) passes the data through unchanged

    def _inv_call(self, td: TensorDictBase) -> TensorDictBase:
        keys = set(td.keys(True, True))
        missing = [k for k in _REQUIRED if k not in keys]
        if missing:
            raise ValueError(
                f"transition lacks {missing}; add() expects env transitions as returned by "
                "env.step(policy(td)) (with a 'next' sub-tensordict)."
            )
        out = td.select(*[k for k in TRANSITION_KEYS if k in keys])
        if ("next", "terminated") not in keys:
            out["next", "terminated"] = out["next", "done"].clone()
        if out["color_heightmap"].dtype != torch.uint8:
            raise ValueError(
                "color_heightmap must be uint8 [3, H, W] (the env contract); got "
                f"{out['color_heightmap'].dtype}."
            )
        out["action"] = out["action"].to(torch.int64)
        return out


def transition_transform() -> Compose:
    """The replay ``transform=`` for pixel DQN transitions (compact storage, float32 samples).

    Adding a transition keeps the loss's keys (:class:`CompactTransition`) and stores the depth
    maps as float16; sampling (and ``rb[index]``) casts them back to float32. Colour stays uint8.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from csar_torchrl.data import make_replay_buffer
        >>> rb = make_replay_buffer(capacity=4, batch_size=1)
        >>> obs = dict(color_heightmap=torch.zeros(3, 4, 4, dtype=torch.uint8),
        ...            depth_heightmap=torch.full((1, 4, 4), 0.05))
        >>> done = torch.ones(1, dtype=torch.bool)
        >>> td = TensorDict(**obs, action=torch.tensor(3), action_value=torch.zeros(16),
        ...                 next=TensorDict(**obs, reward=torch.ones(1), done=done))
        >>> i = rb.add(td)
        >>> rb.storage[i]["depth_heightmap"].dtype, rb[i]["depth_heightmap"].dtype
        (torch.float16, torch.float32)
        >>> "action_value" in rb[i].keys(), bool(rb[i]["next", "terminated"])
        (False, True)
    """
    depth = list(_DEPTH_KEYS)
    return Compose(
        DTypeCastTransform(dtype_in=torch.float16, dtype_out=torch.float32, in_keys=depth,
                           in_keys_inv=depth),
        CompactTransition(),  # inv runs first (Compose inverts in reverse order)
    )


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

    The buffer's ``transform`` is :func:`transition_transform`: ``add`` takes raw env
    transitions and stores them compactly, ``sample`` returns float32 depth.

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
        transform=transition_transform(),
    )

"""Replay buffers for pixel-wise DQN transitions, and their symmetry augmentation."""

from csar_torchrl.data.augment import RandomD4, d4_transform
from csar_torchrl.data.replay import (
    TRANSITION_KEYS,
    CompactTransition,
    make_replay_buffer,
    transition_transform,
)
from csar_torchrl.data.replay_dump import (
    ReplayDumpError,
    dump_replay_atomic,
    load_replay_dump,
)

__all__ = [
    "RandomD4",
    "d4_transform",
    "TRANSITION_KEYS",
    "CompactTransition",
    "transition_transform",
    "make_replay_buffer",
    "dump_replay_atomic",
    "load_replay_dump",
    "ReplayDumpError",
]

"""Replay buffers for pixel-wise DQN transitions, and their symmetry augmentation."""

from csar_torchrl.data.augment import RandomD4, d4_transform
from csar_torchrl.data.replay import (
    EMPTY_MARKER,
    TRANSITION_KEYS,
    ReplayDumpError,
    compact_transition,
    dump_replay_atomic,
    expand_transition,
    load_replay_dump,
    make_replay_buffer,
)

__all__ = [
    "RandomD4",
    "d4_transform",
    "EMPTY_MARKER",
    "TRANSITION_KEYS",
    "compact_transition",
    "expand_transition",
    "make_replay_buffer",
    "dump_replay_atomic",
    "load_replay_dump",
    "ReplayDumpError",
]

"""Inputs that lie or raise, shared by the safety tests and the safety fuzz
(``tests/envs/real/safety_fuzz.py``): a layer must read each value once and send what it checked."""

from __future__ import annotations

import numpy as np

__all__ = ["LyingArray", "LyingFloat", "LyingList", "RaisingArray", "RaisingFloat"]


class LyingFloat(float):
    """A float that ``float()`` reads as ``first`` once, then as ``later``."""

    def __new__(cls, first: float, later: float):
        obj = super().__new__(cls, first)
        obj.later, obj.reads = later, 0
        return obj

    def __float__(self) -> float:
        self.reads += 1
        return float.__float__(self) if self.reads == 1 else float(self.later)


class RaisingFloat(float):
    """A float whose ``__float__`` and ``__repr__`` raise."""

    def __float__(self) -> float:
        raise RuntimeError("__float__ refuses")

    def __repr__(self) -> str:
        raise RuntimeError("__repr__ refuses")


class RaisingArray:
    """An object whose ``__array__`` raises."""

    def __array__(self, dtype=None, copy=None):
        raise RuntimeError("__array__ refuses")


class LyingArray:
    """``first`` for the first ``__array__`` call, ``later`` after."""

    def __init__(self, first, later):
        self.first, self.later, self.reads = first, later, 0

    def __array__(self, dtype=None, copy=None):
        self.reads += 1
        return np.array(self.first if self.reads == 1 else self.later, dtype=dtype)


class LyingList(list):
    """Iterating it (as ``np.asarray`` does) yields ``first``; indexing it (as a driver's
    ``pose[i]`` would) gives ``later``."""

    def __init__(self, first, later):
        super().__init__(later)
        self.first = list(first)

    def __iter__(self):
        return iter(self.first)

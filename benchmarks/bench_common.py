"""Shared pieces of the speed benchmarks (run them as scripts: ``python benchmarks/bench_*.py``)."""

from __future__ import annotations

import torch
from tensordict import TensorDict


def transition(size: int) -> TensorDict:
    """A random transition on the CPU, as an env hands it over (``size`` x ``size`` maps)."""
    def obs():
        return dict(color_heightmap=torch.randint(0, 256, (3, size, size), dtype=torch.uint8),
                    depth_heightmap=torch.rand(1, size, size) * 0.05)
    f = torch.zeros(1, dtype=torch.bool)
    return TensorDict(**obs(), action=torch.randint(size * size, ()),
                      next=TensorDict(**obs(), reward=torch.ones(1), done=f, terminated=f))

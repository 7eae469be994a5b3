"""Epsilon-greedy exploration that can also explore next to the greedy pixel.

TorchRL's ``EGreedyModule`` replaces the greedy pixel, with probability epsilon, by a uniformly
random one. On a 64x64 heightmap most random pixels are bare table, and a random pixel almost
never lands on the few pixels of a narrow flat top (a stepped block's step, an L-shape's arm)
where the cup seals. So the Q-network learns that the middle of such an object fails, but
rarely sees where on it a pick succeeds. ``local_fraction`` of the exploring picks instead go
to the greedy pixel moved by a rounded Gaussian offset of ``local_sigma`` pixels per axis:
the pixel-space analogue of Gaussian action noise in continuous control (TorchRL's
``AdditiveGaussianModule``), with the uniform picks kept for finding other objects.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule

__all__ = ["PixelEGreedyModule"]


class PixelEGreedyModule(EGreedyModule):
    """``EGreedyModule`` over a pixel action ``i * W + j`` with local exploration.

    With probability ``eps`` (annealed as in ``EGreedyModule``) the action is replaced; a
    replaced action is, with probability ``local_fraction``, the greedy pixel plus
    ``round(N(0, local_sigma**2))`` rows and columns (clamped to the grid), otherwise a
    uniformly random pixel. With ``local_fraction=0`` it draws exactly what ``EGreedyModule``
    draws. Under an action mask, a local pixel that the mask forbids becomes a uniform pick
    among the allowed ones.

    Args:
        spec (Categorical): the env's ``Categorical(H*W)`` action spec.
        grid_shape (tuple[int, int]): ``(H, W)`` of the Q-map.
        eps_init, eps_end, annealing_num_steps: as in ``EGreedyModule``.
        local_fraction (float): share of the exploring picks made next to the greedy pixel,
            in [0, 1].
        local_sigma (float): standard deviation of the offset, in pixels (> 0).
        action_key, action_mask_key: as in ``EGreedyModule``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> explore = PixelEGreedyModule(Categorical(64 * 64), grid_shape=(64, 64),
        ...                              eps_init=1.0, eps_end=1.0, local_fraction=1.0,
        ...                              local_sigma=1.5)
        >>> td = TensorDict(action=torch.full((1000,), 32 * 64 + 32), batch_size=[1000])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     a = explore(td)["action"]
        >>> rows, cols = a // 64, a % 64
        >>> bool(((rows - 32).abs() <= 8).all() and ((cols - 32).abs() <= 8).all())
        True
    """

    def __init__(
        self,
        spec: Categorical,
        *,
        grid_shape: tuple[int, int],
        eps_init: float = 1.0,
        eps_end: float = 0.1,
        annealing_num_steps: int = 1000,
        local_fraction: float = 0.0,
        local_sigma: float = 1.5,
        action_key: str = "action",
        action_mask_key: str | None = None,
    ) -> None:
        if not isinstance(spec, Categorical):
            raise ValueError(f"PixelEGreedyModule needs a Categorical(H*W) action spec, got "
                             f"{type(spec).__name__}.")
        h, w = (int(v) for v in grid_shape)
        if h < 1 or w < 1 or h * w != int(spec.space.n):
            raise ValueError(f"grid_shape {tuple(grid_shape)} does not match the action spec's "
                             f"{int(spec.space.n)} pixels; pass the Q-map's (H, W).")
        if not (0.0 <= float(local_fraction) <= 1.0):  # also refuses NaN
            raise ValueError(f"local_fraction must be in [0, 1] (0: uniform exploration only), "
                             f"got {local_fraction}.")
        if not (math.isfinite(float(local_sigma)) and float(local_sigma) > 0):
            raise ValueError(f"local_sigma must be a finite number of pixels > 0, got "
                             f"{local_sigma}.")
        super().__init__(spec, eps_init=float(eps_init), eps_end=float(eps_end),
                         annealing_num_steps=int(annealing_num_steps), action_key=action_key,
                         action_mask_key=action_mask_key)
        self.grid_shape = (h, w)
        self.local_fraction = float(local_fraction)
        self.local_sigma = float(local_sigma)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.local_fraction == 0.0 or exploration_type() not in (ExplorationType.RANDOM,
                                                                      None):
            return super().forward(tensordict)
        greedy = tensordict.get(self.action_key)
        eps = self.eps
        replace = torch.rand(greedy.shape, device=eps.device) < eps
        local = torch.rand(greedy.shape, device=eps.device) < self.local_fraction
        spec = self.spec
        if isinstance(spec, Composite):
            spec = spec[self.action_key]
        if spec.shape != greedy.shape:
            spec = spec.expand(greedy.shape)
        mask = None
        if self.action_mask_key is not None:
            mask = tensordict.get(self.action_mask_key)
            spec.update_mask(mask)
        uniform = spec.rand().to(greedy.device)
        h, w = self.grid_shape
        offset = torch.round(torch.randn(*greedy.shape, 2, device=greedy.device)
                             * self.local_sigma).long()
        rows = (greedy // w + offset[..., 0]).clamp(0, h - 1)
        cols = (greedy % w + offset[..., 1]).clamp(0, w - 1)
        near = rows * w + cols
        if mask is not None:  # a forbidden local pixel: a uniform allowed one instead
            allowed = mask.bool().expand(*greedy.shape, mask.shape[-1])
            local = local & torch.gather(allowed, -1, near.unsqueeze(-1)).squeeze(-1)
        action = torch.where(replace, torch.where(local, near, uniform), greedy)
        tensordict.set(self.action_key, action)
        return tensordict

"""Test-time averaging of a Q-map network over the 8 symmetries of the square heightmap (D4).

A suction Q-map over a top-down heightmap is equivariant to quarter turns and mirrors of the
scene (:mod:`csar_torchrl.data.augment`), but a trained net is so only approximately. Averaging
``g^-1 net(g x)`` over the 8 elements ``g`` gives a Q-map that is exactly equivariant: errors
that depend on the scene's orientation (a pick biased to one side of every top, say) cancel,
and the average of 8 views is less noisy than one. It costs 8 forward passes per action, at
deployment only; training is unchanged.
"""

from __future__ import annotations

import torch
from torch import nn

from csar_torchrl.data.augment import d4_transform

__all__ = ["D4Average"]

_ELEMENTS = [(k, flip) for flip in (False, True) for k in range(4)]


class D4Average(nn.Module):
    """``(color, depth) -> mean_g g^-1 net(g color, g depth)`` over the 8 elements of D4.

    Args:
        net (nn.Module): a Q-map network ``(color [*B, 3, H, W], depth [*B, 1, H, W]) ->
            [*B, 1, H, W]`` with ``H == W`` (e.g. :class:`~csar_torchrl.modules.SuctionNet`).
            It is shared, not copied: the average follows later training of ``net``.

    Examples:
        >>> import torch
        >>> from csar_torchrl.modules import D4Average, SuctionNet
        >>> avg = D4Average(SuctionNet("lite", heightmap_size=16)).eval()
        >>> color = torch.randint(0, 256, (1, 3, 16, 16), dtype=torch.uint8)
        >>> depth = torch.rand(1, 1, 16, 16) * 0.05
        >>> q = avg(color, depth)
        >>> q_turned = avg(torch.rot90(color, 1, (-2, -1)), torch.rot90(depth, 1, (-2, -1)))
        >>> torch.allclose(torch.rot90(q, 1, (-2, -1)), q_turned, atol=1e-5)   # equivariant
        True
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, color_heightmap: torch.Tensor, depth_heightmap: torch.Tensor
                ) -> torch.Tensor:
        if color_heightmap.shape[-1] != color_heightmap.shape[-2]:
            raise ValueError(
                f"D4Average needs square heightmaps (quarter turns), got "
                f"{tuple(color_heightmap.shape[-2:])}."
            )
        batch = color_heightmap.shape[:-3]
        color = color_heightmap.reshape(-1, *color_heightmap.shape[-3:])
        depth = depth_heightmap.reshape(-1, *depth_heightmap.shape[-3:])
        n = color.shape[0]
        # one forward over the 8 views stacked in the batch (eval mode: BatchNorm per sample)
        views_c = torch.cat([d4_transform(color, k, f) for k, f in _ELEMENTS])
        views_d = torch.cat([d4_transform(depth, k, f) for k, f in _ELEMENTS])
        q = self.net(views_c, views_d)
        total = torch.zeros_like(q[:n])
        for i, (k, flip) in enumerate(_ELEMENTS):  # g^-1 = turn back, then mirror back
            back = torch.rot90(q[i * n:(i + 1) * n], -k, dims=(-2, -1))
            total += back.flip(-1) if flip else back
        return (total / len(_ELEMENTS)).reshape(*batch, *q.shape[-3:])

"""Deploy-time filtering of a Q map over the cup's footprint.

A greedy pick takes the single highest pixel of the Q map. Where the map is a noisy plateau over
a top, that pixel can lie anywhere on it, next to an edge as well as in the middle; a real cup
that is larger than the simulated one, or a camera calibration a few millimetres off, then
leaves the rim hanging over the edge. Filtering the map over a small window before the argmax
(a minimum: the pixel whose whole neighbourhood scores high; a mean: a softer version) moves the
pick towards the middle of what the net rates well, as the depth heuristic's distance transform
does for flat tops. It costs one pooling per action, at deployment only; training is unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["QMapFilter", "QMAP_FILTER_MODES"]

QMAP_FILTER_MODES = ("min", "mean")


class QMapFilter(nn.Module):
    """``(color, depth) -> filter_k(net(color, depth))``: a ``k x k`` minimum or mean of the map.

    The map is padded by replicating its border (the workspace edge neither helps nor hurts a
    pixel), so the output has the input's size.

    Args:
        net (nn.Module): a Q-map network ``(color [*B, 3, H, W], depth [*B, 1, H, W]) ->
            [*B, 1, H, W]`` (e.g. :class:`~csar_torchrl.modules.SuctionNet` or
            :class:`~csar_torchrl.modules.D4Average`). It is shared, not copied.

    Keyword Args:
        kernel (int): window side in heightmap pixels, odd and >= 1 (1: the map unchanged).
        mode (str): ``"min"`` or ``"mean"``.

    Examples:
        >>> import torch
        >>> from csar_torchrl.modules import QMapFilter
        >>> class Plateau(torch.nn.Module):   # a flat top of 3x3 pixels plus a lone spike
        ...     def forward(self, color, depth):
        ...         q = torch.zeros(1, 1, 7, 7)
        ...         q[..., 1:4, 1:4] = 1.0
        ...         q[..., 5, 5] = 1.2
        ...         return q
        >>> net = QMapFilter(Plateau(), kernel=3, mode="min")
        >>> q = net(torch.zeros(1, 3, 7, 7), torch.zeros(1, 1, 7, 7))
        >>> divmod(int(q.flatten().argmax()), 7)   # the plateau's middle, not the spike
        (2, 2)
    """

    def __init__(self, net: nn.Module, *, kernel: int = 3, mode: str = "min") -> None:
        super().__init__()
        if isinstance(kernel, bool) or int(kernel) != kernel or kernel < 1 or kernel % 2 == 0:
            raise ValueError(f"QMapFilter kernel must be an odd integer >= 1, got {kernel!r}.")
        if mode not in QMAP_FILTER_MODES:
            raise ValueError(f"QMapFilter mode must be one of {QMAP_FILTER_MODES}, got {mode!r}.")
        self.net, self.kernel, self.mode = net, int(kernel), mode

    def forward(self, color_heightmap: torch.Tensor, depth_heightmap: torch.Tensor
                ) -> torch.Tensor:
        q = self.net(color_heightmap, depth_heightmap)
        if self.kernel == 1:
            return q
        shape = q.shape
        flat = q.reshape(-1, 1, *shape[-2:])
        pad = self.kernel // 2
        flat = F.pad(flat, (pad, pad, pad, pad), mode="replicate")
        if self.mode == "min":
            out = -F.max_pool2d(-flat, self.kernel, stride=1)
        else:
            out = F.avg_pool2d(flat, self.kernel, stride=1)
        return out.reshape(shape)

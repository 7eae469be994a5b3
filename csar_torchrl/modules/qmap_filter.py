"""Deploy-time filtering of a Q map: over the cup's footprint, and by the room the cup has.

A greedy pick takes the single highest pixel of the Q map. Where the map is a noisy plateau over
a top, that pixel can lie anywhere on it, next to an edge as well as in the middle; a real cup
that is larger than the simulated one, or a camera calibration a few millimetres off, then
leaves the rim hanging over the edge. Filtering the map over a small window before the argmax
(a minimum: the pixel whose whole neighbourhood scores high; a mean: a softer version) moves the
pick towards the middle of what the net rates well, as the depth heuristic's distance transform
does for flat tops. It costs one pooling per action, at deployment only; training is unchanged.

:class:`SealFilter` instead keeps the net's choice among the cells where the cup fits: cells
whose room on a flat top of the depth heightmap (:func:`~csar_torchrl.modules.heuristic.
flat_top_distance`) is smaller than the cup's rim radius plus a margin are ranked below every
other cell. The net still chooses the object and the spot; the depth heightmap vetoes the
spots where the rim would hang over an edge or a step.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from csar_torchrl.modules.heuristic import flat_top_distance

__all__ = ["QMapFilter", "QMAP_FILTER_MODES", "SealFilter"]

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


class SealFilter(nn.Module):
    """``(color, depth) -> net(color, depth)`` with the cells where the cup has no room vetoed.

    A cell's room is its distance to the nearest cell off a flat top of the depth heightmap
    (:func:`~csar_torchrl.modules.heuristic.flat_top_distance`, in cells, times
    ``heightmap_resolution``), an under-estimate of the rim's play by up to a cell. Cells with
    less room than ``rim_radius + margin`` get the map's minimum minus one, so a greedy pick
    takes the net's best cell among those where the cup fits. Where no cell has that much room
    the cells with the most room are kept (the depth heuristic's choice, ranked by the net);
    where no cell is flat at all the map is unchanged. No learning: it reads the cup's size and
    the heightmap. Deploy-time only (one distance transform per heightmap on the CPU).

    A guard, not a learned skill: on the simulated cells a Q map of uniform noise behind it
    picks as well as the depth heuristic (docs/results.md, "A seal filter at deployment"), so
    a filtered score says nothing about what the net learnt.

    Args:
        net (nn.Module): a Q-map network ``(color [*B, 3, H, W], depth [*B, 1, H, W]) ->
            [*B, 1, H, W]`` (e.g. :class:`~csar_torchrl.modules.SuctionNet`). Shared, not
            copied.

    Keyword Args:
        rim_radius (float): the suction cup's rim radius (metres): 0.013 on the simulated real
            cell (``RealityGap.seal_check()``), 0.010 in the sim (``SealCheck``).
        heightmap_resolution (float): metres per heightmap cell.
        margin (float): extra room required beyond the rim (metres), e.g. for a hand-eye
            calibration error.
        min_height, flatness_tolerance (float): what counts as a flat object cell, as in
            :class:`~csar_torchrl.modules.DepthHeuristicPolicy`.

    Examples:
        >>> import torch
        >>> from csar_torchrl.modules import SealFilter
        >>> class EdgeLover(torch.nn.Module):   # rates the top's edge highest
        ...     def forward(self, color, depth):
        ...         q = depth.clone()
        ...         q[..., 4, 4] += 1.0
        ...         return q
        >>> depth = torch.zeros(1, 1, 16, 16)
        >>> depth[..., 4:11, 4:11] = 0.03               # one 7 x 7 flat top, 7 mm cells
        >>> net = SealFilter(EdgeLover(), rim_radius=0.013, heightmap_resolution=0.007)
        >>> q = net(torch.zeros(1, 3, 16, 16), depth)
        >>> i, j = divmod(int(q.flatten().argmax()), 16)
        >>> (i, j) != (4, 4), bool(net.room(depth)[0, 0, i, j] >= 0.013)  # a cell with room
        (True, True)
    """

    def __init__(self, net: nn.Module, *, rim_radius: float, heightmap_resolution: float,
                 margin: float = 0.0, min_height: float = 0.01,
                 flatness_tolerance: float = 0.004) -> None:
        super().__init__()
        values = dict(rim_radius=rim_radius, heightmap_resolution=heightmap_resolution,
                      margin=margin, min_height=min_height,
                      flatness_tolerance=flatness_tolerance)
        for name, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"SealFilter {name} must be a finite number (metres), got {v!r}.")
        if rim_radius <= 0 or heightmap_resolution <= 0 or flatness_tolerance <= 0:
            raise ValueError(
                "SealFilter needs rim_radius, heightmap_resolution and flatness_tolerance > 0 "
                f"(metres), got {rim_radius}, {heightmap_resolution}, {flatness_tolerance}.")
        if margin < 0 or min_height < 0:
            raise ValueError(f"SealFilter needs margin >= 0 and min_height >= 0 (metres), got "
                             f"{margin} and {min_height}.")
        self.net = net
        self.rim_radius, self.heightmap_resolution = float(rim_radius), float(heightmap_resolution)
        self.margin, self.min_height = float(margin), float(min_height)
        self.flatness_tolerance = float(flatness_tolerance)

    def room(self, depth_heightmap: torch.Tensor) -> torch.Tensor:
        """Each cell's room for the rim (metres; 0 off the flat tops), ``[*B, 1, H, W]``."""
        flat = depth_heightmap.detach().float().cpu().reshape(-1, *depth_heightmap.shape[-2:])
        dist = np.stack([flat_top_distance(d, min_height=self.min_height,
                                           flatness_tolerance=self.flatness_tolerance)
                         for d in flat.numpy()])
        return torch.from_numpy(dist * self.heightmap_resolution).to(
            depth_heightmap.device).reshape(depth_heightmap.shape)

    def forward(self, color_heightmap: torch.Tensor, depth_heightmap: torch.Tensor
                ) -> torch.Tensor:
        q = self.net(color_heightmap, depth_heightmap)
        room = self.room(depth_heightmap).reshape(-1, q.shape[-2] * q.shape[-1])
        flat_q = q.reshape(room.shape)
        best = room.max(-1, keepdim=True).values
        need = best.clamp(max=self.rim_radius + self.margin)
        keep = (room >= need - 1e-9) | (best <= 0)  # no flat cell: the map as it is
        floor = flat_q.detach().min(-1, keepdim=True).values - 1.0
        return torch.where(keep, flat_q, floor.to(flat_q.dtype)).reshape(q.shape)

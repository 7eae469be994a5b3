"""A depth-only suction heuristic (no learning): the centre of the largest flat top.

The baseline every learned suction policy should beat. On the depth heightmap ``d`` (metres above
the table) it

1. median-filters ``d`` (3x3) against depth noise and missing pixels;
2. marks *flat object cells*: higher than ``min_height`` and with a local height range (over a
   3x3 neighbourhood) of at most ``flatness_tolerance`` -- edges and steps are not flat, so they
   cut the tops into separate regions;
3. takes the distance transform of that mask (each cell's distance to the nearest non-flat or
   non-object cell) and picks its maximum: the centre of the largest disc that fits on a flat
   top, which is the distance-transform centre of the largest flat region for convex tops.
   Ties go to the higher cell, then to the lower index.

When no cell is flat it picks the highest cell (and the centre cell on an empty heightmap).

It is a TorchRL-style module: ``in_keys=["depth_heightmap"]``, ``out_keys=["action",
"action_value"]`` (the row-major pixel ``i * W + j`` of ``Categorical(H*W)`` and every cell's
score); any leading batch dimensions work.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["DepthHeuristicPolicy", "flat_top_centre", "flat_top_distance", "flat_top_scores"]


def _heightmap_2d(depth: np.ndarray) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim == 3:
        d = d[0]
    if d.ndim != 2:
        raise ValueError(f"a depth heightmap must be [H, W] or [1, H, W], got shape "
                         f"{np.asarray(depth).shape}.")
    return d


def _flat_cells(d: np.ndarray, min_height: float, flatness_tolerance: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """The median-filtered heightmap and its flat object cells (steps 1-2 of the module doc)."""
    d = cv2.medianBlur(np.ascontiguousarray(d), 3)
    kernel = np.ones((3, 3), np.uint8)
    local_range = cv2.dilate(d, kernel) - cv2.erode(d, kernel)
    return d, (d > min_height) & (local_range <= flatness_tolerance)


def _distance(flat: np.ndarray) -> np.ndarray:
    padded = np.pad(flat, 1).astype(np.uint8)  # the heightmap's border is not a flat top
    return cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]


def flat_top_distance(
    depth: np.ndarray, *, min_height: float = 0.01, flatness_tolerance: float = 0.004
) -> np.ndarray:
    """Each cell's distance (in cells) to the nearest cell that is not on a flat top; 0 off
    the flat tops. Steps 1-3 of the module doc, on one heightmap ``[H, W]`` (or ``[1, H, W]``).

    Times the heightmap's resolution it bounds the room a suction cup has around that cell:
    the room the depth heuristic maximises and :class:`~csar_torchrl.modules.SealFilter`
    requires.

    Examples:
        >>> d = np.zeros((16, 16), np.float32)
        >>> d[4:11, 4:11] = 0.03    # a 7 x 7 flat top
        >>> dist = flat_top_distance(d)
        >>> float(dist[0, 0]), float(dist[7, 4])   # the table, and the top's edge (not flat)
        (0.0, 0.0)
        >>> round(float(dist[7, 7]), 2)   # the centre; the median filter rounds the corners
        2.83
    """
    d, flat = _flat_cells(_heightmap_2d(depth), min_height, flatness_tolerance)
    return _distance(flat)


def flat_top_scores(
    depth: np.ndarray, *, min_height: float = 0.01, flatness_tolerance: float = 0.004
) -> np.ndarray:
    """The heuristic's score of every cell of one depth heightmap ``[H, W]`` (or ``[1, H, W]``).

    The score is the cell's distance (cells) to the nearest non-flat or non-object cell; the
    cells tied for the largest distance get ``best + height`` instead, so the argmax (first
    index among equals) is :func:`flat_top_centre`'s pick. With no flat cell it is the height
    (no object at all: 1 at the centre cell, 0 elsewhere).

    Examples:
        >>> d = np.zeros((16, 16), np.float32)
        >>> d[8:15, 6:13] = 0.03
        >>> divmod(int(np.argmax(flat_top_scores(d))), 16)
        (11, 9)
    """
    d, flat = _flat_cells(_heightmap_2d(depth), min_height, flatness_tolerance)
    h, w = d.shape
    if not flat.any():
        if not (d > min_height).any():
            score = np.zeros((h, w), np.float32)
            score[h // 2, w // 2] = 1.0
            return score
        return d
    dist = _distance(flat)
    best = dist.max()
    top = dist >= best - 1e-6  # ties: the higher cell (argmax: lowest index first)
    return np.where(top, best + np.maximum(d, 0.0), dist).astype(np.float32)


def flat_top_centre(
    depth: np.ndarray, *, min_height: float = 0.01, flatness_tolerance: float = 0.004
) -> tuple[int, int]:
    """The heuristic's pixel ``(i, j)`` on one depth heightmap ``[H, W]`` (or ``[1, H, W]``).

    Examples:
        >>> d = np.zeros((16, 16), np.float32)
        >>> d[2:6, 2:6] = 0.05      # a small box
        >>> d[8:15, 6:13] = 0.03    # a larger, lower box: its centre has more room
        >>> flat_top_centre(d)
        (11, 9)
    """
    score = flat_top_scores(depth, min_height=min_height, flatness_tolerance=flatness_tolerance)
    i, j = divmod(int(np.argmax(score)), score.shape[1])
    return i, j


class DepthHeuristicPolicy(TensorDictModuleBase):
    """Greedy depth-only suction policy: the centre of the largest flat top (no learning).

    Keyword Args:
        min_height (float): cells higher than this (metres above the table) are objects.
        flatness_tolerance (float): largest local height range (metres, over 3x3 cells) of a
            flat cell; about the cup's flatness tolerance plus the depth noise.
        in_key, out_key: the depth heightmap key and the action key.
        value_key: where the per-cell scores go (:func:`flat_top_scores`, flat ``[*B, H*W]``;
            the argmax is the action), like a Q actor's ``"action_value"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from csar_torchrl.modules import DepthHeuristicPolicy
        >>> depth = torch.zeros(1, 32, 32)
        >>> depth[0, 10:20, 4:14] = 0.05                        # one 10 x 10 flat top
        >>> td = DepthHeuristicPolicy()(TensorDict(depth_heightmap=depth))
        >>> divmod(int(td["action"]), 32) in {(14, 8), (14, 9), (15, 8), (15, 9)}
        True
    """

    def __init__(
        self,
        *,
        min_height: float = 0.01,
        flatness_tolerance: float = 0.004,
        in_key: str = "depth_heightmap",
        out_key: str = "action",
        value_key: str = "action_value",
    ) -> None:
        super().__init__()
        if min_height < 0 or flatness_tolerance <= 0:
            raise ValueError(
                f"DepthHeuristicPolicy needs min_height >= 0 and flatness_tolerance > 0 "
                f"(metres), got {min_height} and {flatness_tolerance}."
            )
        self.min_height = float(min_height)
        self.flatness_tolerance = float(flatness_tolerance)
        self.in_keys = [in_key]
        self.out_keys = [out_key, value_key]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        depth = tensordict.get(self.in_keys[0])
        if depth.ndim < 3 or depth.shape[-3] != 1:
            raise ValueError(
                f"{self.in_keys[0]!r} must be [*B, 1, H, W] (metres above the table), got shape "
                f"{tuple(depth.shape)}."
            )
        flat = depth.detach().cpu().float().reshape(-1, *depth.shape[-2:]).numpy()
        scores = np.stack([flat_top_scores(d, min_height=self.min_height,
                                           flatness_tolerance=self.flatness_tolerance).ravel()
                           for d in flat])
        values = torch.from_numpy(scores).to(depth.device).reshape(*depth.shape[:-3], -1)
        tensordict.set(self.out_keys[0], values.argmax(-1))
        tensordict.set(self.out_keys[1], values)
        return tensordict

"""Where the robot reset may put an object down: free spots of the workspace.

A put-down centre is free when its distance to everything higher than
:data:`OBJECT_MIN_HEIGHT` in the depth heightmap (and to the objects already put down in this
reset, which the heightmap does not show yet) is at least the object's footprint radius plus
the placement margin, and the footprint stays inside the workspace. :class:`FreeSpotPlanner`
samples centres uniformly over the workspace; when the samples miss, it scans every heightmap
cell and picks one of the free ones at random.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from csar_torchrl.envs.heightmap import Workspace

__all__ = ["FreeSpotPlanner", "OBJECT_MIN_HEIGHT", "object_pixels"]

#: heightmap cells higher than this above the table hold an object (metres)
OBJECT_MIN_HEIGHT = 0.01
#: openings narrower than this are depth noise, not objects (every object is wider; metres)
NOISE_WIDTH = 0.015


def object_pixels(depth: np.ndarray, resolution: float) -> np.ndarray:
    """Heightmap cells with something higher than :data:`OBJECT_MIN_HEIGHT` on them, without
    isolated depth noise (a morphological opening about :data:`NOISE_WIDTH` wide).

    Examples:
        >>> depth = np.zeros((20, 20)); depth[5:12, 5:12] = 0.05; depth[15, 15] = 0.05
        >>> occ = object_pixels(depth, 0.005)
        >>> bool(occ[8, 8]), bool(occ[15, 15])  # the object stays, the speck goes
        (True, False)
    """
    occ = (np.asarray(depth) > OBJECT_MIN_HEIGHT).astype(np.uint8)
    k = max(3, int(math.ceil(NOISE_WIDTH / resolution)) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    return cv2.morphologyEx(occ, cv2.MORPH_OPEN, kernel).astype(bool)


class FreeSpotPlanner:
    """Random free put-down centres in a workspace, for objects of one footprint radius.

    Args:
        workspace: the heightmap grid.

    Keyword Args:
        object_radius: footprint radius of the object to put down (metres).
        margin: free gap kept around it (metres).
        samples: random candidates tried before the full scan.
        seed: seed of the choice (:meth:`seed` re-seeds it).

    Attributes:
        objects: the occupied heightmap cells (:meth:`look` sets them).
        placed: ``(x, y)`` of the objects put down since, which count as discs of ``radius``.

    Examples:
        >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
        >>> planner = FreeSpotPlanner(ws, object_radius=0.046, margin=0.01)
        >>> planner.look(np.zeros(ws.shape))
        >>> x, y = planner.free_spot(); planner.put_down(x, y)
        >>> bool(ws.contains(x, y)), len(planner.placed)
        (True, 1)
    """

    def __init__(self, workspace: Workspace, *, object_radius: float, margin: float,
                 samples: int = 200, seed: int = 0):
        self.workspace = workspace
        self.object_radius = float(object_radius)
        self.margin = float(margin)
        self.samples = int(samples)
        self._rng = np.random.default_rng(seed)
        self.objects = np.zeros(workspace.shape, dtype=bool)
        self.placed: list[tuple[float, float]] = []

    def seed(self, seed: int) -> None:
        """Re-seed the random choice."""
        self._rng = np.random.default_rng(int(seed))

    def look(self, depth: np.ndarray) -> None:
        """Take the occupied cells from a depth heightmap ``[H, W]``; forget the put-downs
        (the heightmap now shows them with their true outlines)."""
        self.objects = object_pixels(depth, self.workspace.resolution)
        self.placed = []

    def put_down(self, x: float, y: float) -> None:
        """An object was put down at ``(x, y)`` (it counts as a disc until the next look)."""
        self.placed.append((float(x), float(y)))

    def free_spot(self) -> tuple[float, float] | None:
        """A random put-down centre with the full clearance, or ``None`` if none exists."""
        ws, res = self.workspace, self.workspace.resolution
        (x0, x1), (y0, y1), _ = ws.bounds
        r, m = self.object_radius, self.margin
        lo_x, hi_x = x0 + r + 0.5 * m, x1 - r - 0.5 * m
        lo_y, hi_y = y0 + r + 0.5 * m, y1 - r - 0.5 * m
        if lo_x > hi_x or lo_y > hi_y:
            return None
        objects = self.objects
        if objects.any():
            # metres from each cell centre to the nearest occupied cell's edge
            dist = cv2.distanceTransform((~objects).astype(np.uint8), cv2.DIST_L2,
                                         cv2.DIST_MASK_PRECISE) * res - 0.5 * res
        else:
            dist = np.full(objects.shape, np.inf)
        placed = np.asarray(self.placed, dtype=np.float64).reshape(-1, 2)

        def fits(x, y):
            x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
            i, j = ws.world_to_pixel(x, y)
            i, j = np.clip(i, 0, dist.shape[0] - 1), np.clip(j, 0, dist.shape[1] - 1)
            ok = (dist[i, j] >= r + m) & (x >= lo_x) & (x <= hi_x) & (y >= lo_y) & (y <= hi_y)
            for px, py in placed:  # put down in this reset, not in the heightmap yet
                ok &= np.hypot(x - px, y - py) >= 2 * r + m
            return ok

        for _ in range(self.samples):
            x, y = self._rng.uniform(lo_x, hi_x), self._rng.uniform(lo_y, hi_y)
            if bool(fits(x, y)):
                return float(x), float(y)
        h, w = ws.shape
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        cx, cy = x0 + (jj + 0.5) * res, y0 + (ii + 0.5) * res
        ok = fits(cx, cy)
        if not ok.any():
            return None
        idx = np.flatnonzero(ok)
        n = idx[self._rng.integers(len(idx))]
        return float(cx.flat[n]), float(cy.flat[n])

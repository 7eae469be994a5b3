"""Top-down heightmaps: the workspace grid, pixel <-> world conversions and RGB-D projection.

This is the one place where an RGB-D image becomes the paper's colour heightmap ``c`` and depth
heightmap ``d``. It is vectorised NumPy (plus a torch scatter-max and OpenCV neighbourhood
filters) and shared by the simulator and the real robot.

Grid convention (row-major, the same as the action index ``i * W + j``):

- row ``i`` runs along world ``+y``, column ``j`` along world ``+x``;
- the centre of cell ``(i, j)`` is ``x = x_min + (j + 0.5) * res``, ``y = y_min + (i + 0.5) * res``;
- ``depth_heightmap[0, i, j]`` is the height above the table (``z - z_min``) of the highest
  observed point in the cell, in metres, clipped to ``[0, z_max - z_min]``;
- colour heightmaps are ``uint8 [3, H, W]``, depth heightmaps ``float32 [1, H, W]``, never NaN.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from csar_torchrl.envs.camera import PinholeCamera

__all__ = [
    "Workspace",
    "project_to_heightmap",
    "fill_holes",
    "points_from_depth",
    "check_camera_sees_workspace",
    "PAPER_WORKSPACE_SIZE",
    "DEFAULT_WORKSPACE_CENTER",
]

#: the paper's workspace side (metres): 224 heightmap pixels of 2 mm, the sim's and the real
#: cell's default
PAPER_WORKSPACE_SIZE = 0.448
#: the default ``(x, y)`` of the workspace centre in the robot base frame (metres)
DEFAULT_WORKSPACE_CENTER = (0.45, 0.0)


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned workspace box over the table and its heightmap grid.

    Args:
        bounds: ``((x_min, x_max), (y_min, y_max), (z_min, z_max))`` in world metres; ``z_min``
            is the table surface.
        resolution: metres per heightmap pixel.

    The heightmap shape ``(H, W)`` is derived: ``H = (y_max - y_min) / resolution`` and
    ``W = (x_max - x_min) / resolution``; both must be whole numbers (within 1e-6).

    Examples:
        >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.002)
        >>> ws.shape
        (224, 224)
        >>> i, j = ws.world_to_pixel(0.45, 0.0)
        >>> (int(i), int(j))
        (112, 112)
    """

    bounds: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    resolution: float

    def __post_init__(self) -> None:
        b = np.asarray(self.bounds, dtype=np.float64)
        if b.shape != (3, 2):
            raise ValueError(
                "Workspace bounds must be ((x_min, x_max), (y_min, y_max), (z_min, z_max)); "
                f"got an array of shape {b.shape}."
            )
        if not np.all(b[:, 1] > b[:, 0]):
            raise ValueError(f"Workspace bounds need min < max on every axis, got {b.tolist()}.")
        if not self.resolution > 0:
            raise ValueError(f"Heightmap resolution must be > 0 m/px, got {self.resolution}.")
        for axis, name in ((0, "x"), (1, "y")):
            n = (b[axis, 1] - b[axis, 0]) / self.resolution
            if abs(n - round(n)) > 1e-6 or round(n) < 1:
                raise ValueError(
                    f"Workspace {name} extent {b[axis, 1] - b[axis, 0]:.6g} m is not a whole "
                    f"number of {self.resolution} m pixels ({n:.4f}); choose a resolution that "
                    "divides the extent (e.g. 0.448 m at 0.002 m/px = 224 px)."
                )
        object.__setattr__(self, "bounds", tuple(tuple(float(v) for v in row) for row in b))

    @classmethod
    def centered(
        cls,
        center: tuple[float, float],
        *,
        size: float,
        resolution: float,
        z_min: float = 0.0,
        z_max: float = 0.3,
    ) -> Workspace:
        """A square workspace of side ``size`` centred at ``center`` (x, y)."""
        cx, cy = center
        h = size / 2.0
        return cls(((cx - h, cx + h), (cy - h, cy + h), (z_min, z_max)), resolution)

    @classmethod
    def from_heightmap_size(
        cls,
        center: tuple[float, float],
        *,
        heightmap_size: int,
        resolution: float,
        z_min: float = 0.0,
        z_max: float = 0.3,
    ) -> Workspace:
        """A square workspace of ``heightmap_size`` pixels at ``resolution`` m/px."""
        return cls.centered(
            center, size=heightmap_size * resolution, resolution=resolution, z_min=z_min,
            z_max=z_max,
        )

    @classmethod
    def for_heightmap(
        cls,
        center: tuple[float, float],
        *,
        heightmap_size: int,
        resolution: float,
        size: float,
        table_height: float = 0.0,
    ) -> Workspace:
        """The square workspace of side ``size`` that an env's ``heightmap_size`` must tile.

        Raises:
            ValueError: ``size / resolution`` is not ``heightmap_size`` pixels (the message
                gives the resolution that fits).
        """
        if int(heightmap_size) != heightmap_size or heightmap_size < 8:
            raise ValueError(f"heightmap_size must be an integer >= 8, got {heightmap_size}.")
        n = size / resolution
        if abs(n - round(n)) > 1e-6 or round(n) != heightmap_size:
            raise ValueError(
                f"heightmap_size {heightmap_size} does not match the workspace: "
                f"{size} m at {resolution} m/px is {n:.3f} px; pass "
                f"heightmap_resolution={size / heightmap_size:.6g} (or a "
                "workspace_size equal to heightmap_size * heightmap_resolution)."
            )
        workspace = cls.centered(
            center, size=size, resolution=resolution, z_min=table_height,
            z_max=table_height + 0.3,
        )
        workspace.check_size(int(heightmap_size))
        return workspace

    @property
    def shape(self) -> tuple[int, int]:
        """Heightmap ``(H, W)``: rows along y, columns along x."""
        (x0, x1), (y0, y1), _ = self.bounds
        return int(round((y1 - y0) / self.resolution)), int(round((x1 - x0) / self.resolution))

    @property
    def table_z(self) -> float:
        return self.bounds[2][0]

    @property
    def max_height(self) -> float:
        """Largest representable height above the table."""
        return self.bounds[2][1] - self.bounds[2][0]

    @property
    def center(self) -> tuple[float, float]:
        (x0, x1), (y0, y1), _ = self.bounds
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))

    @property
    def size(self) -> tuple[float, float]:
        """Extent ``(x, y)`` in metres."""
        (x0, x1), (y0, y1), _ = self.bounds
        return (x1 - x0, y1 - y0)

    def corners(self, z: float | None = None) -> np.ndarray:
        """The four ``[x, y, z]`` corners at height ``z`` (default: the table)."""
        (x0, x1), (y0, y1), (z0, _) = self.bounds
        z = z0 if z is None else z
        return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=np.float64)

    def check_size(self, heightmap_size: int | tuple[int, int]) -> None:
        """Raise a ``ValueError`` if the grid is not ``heightmap_size``."""
        hw = (heightmap_size, heightmap_size) if np.isscalar(heightmap_size) else heightmap_size
        if tuple(hw) != self.shape:
            raise ValueError(
                f"heightmap_size {tuple(hw)} does not match the workspace: {self.size[0]:.4g} x "
                f"{self.size[1]:.4g} m at {self.resolution} m/px gives {self.shape}; change "
                "heightmap_size, heightmap_resolution or the workspace size so that "
                "size = heightmap_size * resolution."
            )

    def pixel_to_world(self, i, j, height=0.0) -> np.ndarray:
        """Cell centre(s) ``(i, j)`` -> world ``[..., 3]`` points; ``height`` above the table."""
        (x0, _), (y0, _), (z0, _) = self.bounds
        i, j, height = np.broadcast_arrays(
            np.asarray(i, np.float64), np.asarray(j, np.float64), np.asarray(height, np.float64)
        )
        x = x0 + (j + 0.5) * self.resolution
        y = y0 + (i + 0.5) * self.resolution
        return np.stack([x, y, z0 + height], axis=-1)

    def world_to_pixel(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """World ``x, y`` -> integer cell ``(i, j)`` (may lie outside the grid; see
        :meth:`contains`)."""
        (x0, _), (y0, _), _ = self.bounds
        j = np.floor((np.asarray(x, np.float64) - x0) / self.resolution).astype(np.int64)
        i = np.floor((np.asarray(y, np.float64) - y0) / self.resolution).astype(np.int64)
        return i, j

    def contains(self, x, y) -> np.ndarray:
        """Whether world ``x, y`` lie inside the workspace rectangle."""
        (x0, x1), (y0, y1), _ = self.bounds
        x, y = np.asarray(x), np.asarray(y)
        return (x >= x0) & (x < x1) & (y >= y0) & (y < y1)

    def index_to_pixel(self, index: int) -> tuple[int, int]:
        """Row-major action index ``i * W + j`` -> ``(i, j)``."""
        h, w = self.shape
        index = int(index)
        if not 0 <= index < h * w:
            raise ValueError(
                f"Action {index} is outside [0, {h * w}) for a {h}x{w} heightmap; pass the "
                "row-major pixel index i * W + j."
            )
        return divmod(index, w)


@functools.lru_cache(maxsize=8)
def _ray_grid(width: int, height: int, fx: float, fy: float, cx: float, cy: float):
    """Normalised image coordinates ``(u - cx) / fx`` and ``(v - cy) / fy`` (cached)."""
    v, u = np.indices((height, width), dtype=np.float32)
    return ((u - cx) / fx).reshape(-1), ((v - cy) / fy).reshape(-1)


def points_from_depth(depth: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a metric depth image ``[h, w]`` into world points.

    Returns:
        ``(points [N, 3] float32, valid [N])``: the world points of all pixels (row-major) and a
        mask of pixels with a finite depth inside the clipping range (depth 0 = invalid, as
        Kinect and RealSense report it).
    """
    k = camera.intrinsics
    depth = np.asarray(depth)
    if depth.shape != (k.height, k.width):
        raise ValueError(
            f"Depth image shape {depth.shape} does not match the camera intrinsics "
            f"({k.height}, {k.width}); pass the image the intrinsics describe."
        )
    gx, gy = _ray_grid(k.width, k.height, k.fx, k.fy, k.cx, k.cy)
    z = depth.reshape(-1).astype(np.float32, copy=False)
    valid = np.isfinite(z) & (z > camera.near) & (z < camera.far)
    z = np.where(valid, z, np.float32(0.0))
    xc, yc = gx * z, gy * z
    t = camera.pose.matrix.astype(np.float32)
    pts = np.empty((z.shape[0], 3), dtype=np.float32)
    for row in range(3):  # R @ p_c + t, one component at a time (much faster than matmul here)
        pts[:, row] = t[row, 0] * xc + t[row, 1] * yc + t[row, 2] * z + t[row, 3]
    return pts, valid


def fill_holes(
    color: np.ndarray,
    depth: np.ndarray,
    valid: np.ndarray,
    *,
    min_neighbors: int = 5,
    max_iterations: int = 32,
) -> tuple[np.ndarray, np.ndarray]:
    """Fill unobserved cells, growing inwards from well-supported edges.

    A hole with at least ``min_neighbors`` observed 8-neighbours takes the *lowest* of them
    (and its colour); this repeats, so sampling gaps inside a surface close at once and
    occlusion shadows (the table hidden behind a tall object) mostly fill from the table side.
    Where a shadow cell's only observed neighbours belong to the object (a narrow shadow in a
    concave corner) the object can grow by a few cells into it; use ``fill=False`` in the real
    projector for accuracy measurements. Cells still empty after
    ``max_iterations`` rounds get height 0 (table) and black colour.

    Args:
        color: ``uint8 [3, H, W]``.
        depth: ``float32 [1, H, W]``.
        valid: ``bool [H, W]`` observed cells.
    """
    color = color.copy()
    d = np.where(valid, depth[0], np.inf).astype(np.float32)
    valid = valid.copy()
    h, w = valid.shape
    ring = np.ones((3, 3), np.uint8)
    ring[1, 1] = 0
    for _ in range(max_iterations):
        if valid.all():
            break
        count = cv2.filter2D(valid.astype(np.float32), -1, ring.astype(np.float32),
                             borderType=cv2.BORDER_CONSTANT)
        newly = ~valid & (count >= min_neighbors - 0.5)
        if not newly.any():
            break
        lowest = cv2.erode(d, ring, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
        ii, jj = np.nonzero(newly)
        target = lowest[ii, jj]
        src_i, src_j = np.full(ii.shape, -1), np.full(ii.shape, -1)
        for di, dj in _NEIGHBOURS:  # colour of the first neighbour reaching the minimum
            ni, nj = ii + di, jj + dj
            inside = (ni >= 0) & (ni < h) & (nj >= 0) & (nj < w)
            ni_c, nj_c = np.clip(ni, 0, h - 1), np.clip(nj, 0, w - 1)
            take = (src_i < 0) & inside & valid[ni_c, nj_c] & (d[ni_c, nj_c] == target)
            src_i[take], src_j[take] = ni[take], nj[take]
        d[ii, jj] = target
        color[:, ii, jj] = color[:, src_i, src_j]
        valid[ii, jj] = True
    d = np.where(np.isfinite(d), d, 0.0)
    color = np.where(valid[None], color, 0).astype(np.uint8)
    return color, d[None].astype(np.float32)


_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def project_to_heightmap(
    color_image: np.ndarray,
    depth_image: np.ndarray,
    camera: PinholeCamera,
    workspace: Workspace,
    *,
    fill: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic projection of an RGB-D image along gravity into heightmaps.

    Back-projects every pixel with its depth and the camera intrinsics, transforms the points to
    the world with the camera pose, keeps the highest point per workspace cell, and fills holes.

    Args:
        color_image: ``uint8 [h, w, 3]`` RGB image.
        depth_image: ``float [h, w]`` metric depth (camera z; 0 or non-finite = invalid).
        camera: the :class:`~csar_torchrl.envs.camera.PinholeCamera` that took the images.
        workspace: the :class:`Workspace` grid.

    Keyword Args:
        fill: fill unobserved cells (see :func:`fill_holes`).

    Returns:
        ``(color_heightmap uint8 [3, H, W], depth_heightmap float32 [1, H, W])``.

    Examples:
        >>> from csar_torchrl.envs.camera import PinholeCamera
        >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.002)
        >>> cam = PinholeCamera.top_down(center=(0.45, 0.0), height=0.6)
        >>> depth = np.full((480, 640), 0.6)            # a bare table 0.6 m below the camera
        >>> rgb = np.full((480, 640, 3), 128, np.uint8)
        >>> c, d = project_to_heightmap(rgb, depth, cam, ws)
        >>> c.shape, d.shape, float(abs(d).max()) < 1e-6
        ((3, 224, 224), (1, 224, 224), True)
    """
    color_image = np.asarray(color_image)
    if color_image.ndim != 3 or color_image.shape[2] < 3:
        raise ValueError(
            f"color_image must be [h, w, 3] RGB, got shape {color_image.shape}; pass an HxWx3 "
            "(or HxWx4 RGBA) array."
        )
    pts, valid = points_from_depth(depth_image, camera)
    (x0, _), (y0, _), (z0, z1) = workspace.bounds
    h, w = workspace.shape
    res = workspace.resolution
    jj = np.floor((pts[:, 0] - x0) / res)
    ii = np.floor((pts[:, 1] - y0) / res)
    keep = valid & (jj >= 0) & (jj < w) & (ii >= 0) & (ii < h) & (pts[:, 2] < z1)
    cell = (ii[keep] * w + jj[keep]).astype(np.int64)
    height = np.clip(pts[keep, 2] - z0, 0.0, z1 - z0).astype(np.float32)
    rgb = color_image[..., :3].reshape(-1, 3)[keep]
    # Highest point per cell (scatter-max), then the colour of that point (the highest index
    # among the points reaching the maximum, so ties are resolved deterministically).
    cell_t = torch.from_numpy(cell)
    height_t = torch.from_numpy(height.astype(np.float32))
    hmax = torch.full((h * w,), -1.0).scatter_reduce_(0, cell_t, height_t, "amax")
    index = torch.arange(cell_t.numel(), dtype=torch.int64)
    candidate = torch.where(height_t >= hmax[cell_t], index, torch.full_like(index, -1))
    winner = torch.full((h * w,), -1, dtype=torch.int64).scatter_reduce_(
        0, cell_t, candidate, "amax"
    ).numpy()
    observed = winner >= 0
    depth_hm = np.where(observed, hmax.numpy(), 0.0).astype(np.float32)
    color_hm = np.zeros((h * w, 3), dtype=np.uint8)
    color_hm[observed] = rgb[winner[observed]]
    color_hm = color_hm.reshape(h, w, 3).transpose(2, 0, 1)
    depth_hm = depth_hm.reshape(1, h, w)
    if fill:
        color_hm, depth_hm = fill_holes(color_hm, depth_hm, observed.reshape(h, w))
    return np.ascontiguousarray(color_hm), np.ascontiguousarray(depth_hm)


def check_camera_sees_workspace(camera: PinholeCamera, workspace: Workspace) -> None:
    """Raise a ``ValueError`` if any workspace corner (at table height and at the top of the
    box used for objects, 0.1 m) falls outside the image or the clipping range."""
    top = min(workspace.max_height, 0.1) + workspace.table_z
    corners = np.concatenate([workspace.corners(), workspace.corners(top)])
    seen = camera.sees(corners)
    if not seen.all():
        missing = corners[~seen].round(3).tolist()
        raise ValueError(
            f"The camera cannot see the whole workspace: corners {missing} fall outside its "
            f"{camera.intrinsics.width}x{camera.intrinsics.height} image or its "
            f"[{camera.near}, {camera.far}] m clip range; raise the camera, widen its field of "
            "view, or point it at the workspace centre."
        )

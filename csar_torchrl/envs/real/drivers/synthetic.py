"""An exact, analytic RGB-D ray caster for table-top scenes seen through a distorted lens.

Used as ground truth by tests (undistortion + projection accuracy) and by
:class:`~csar_torchrl.envs.real.drivers.cameras.StaticCamera`. Every pixel of the *distorted* image
is turned into its true ray with ``cv2.undistortPoints``, then intersected with the table plane and
the top faces of axis-aligned boxes (side faces are not modelled: the scenes are seen from
above, and only top faces reach a heightmap cell's maximum).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from csar_torchrl.envs.camera import CameraIntrinsics


@dataclass(frozen=True)
class SceneBox:
    """A box standing on the table: centre ``(x, y)``, ``size (sx, sy)``, ``height``, RGB."""

    x: float
    y: float
    size: tuple[float, float] = (0.065, 0.065)
    height: float = 0.065
    color: tuple[int, int, int] = (200, 40, 40)


def render_table_scene(
    intrinsics: CameraIntrinsics,
    distortion,
    T_base_camera,
    boxes=(),
    *,
    table_z: float = 0.0,
    table_color=(120, 120, 120),
) -> tuple[np.ndarray, np.ndarray]:
    """Render ``(color uint8 [H, W, 3], depth float32 [H, W])`` (camera-z metres, 0 = no hit).

    Examples:
        >>> from csar_torchrl.envs.camera import PinholeCamera
        >>> cam = PinholeCamera.top_down(center=(0.5, 0.0), height=0.7)
        >>> c, d = render_table_scene(cam.intrinsics, np.zeros(5), cam.pose.matrix)
        >>> round(float(d[240, 320]), 6)
        0.7
    """
    k = intrinsics
    K = k.matrix
    v, u = np.indices((k.height, k.width), dtype=np.float64)
    pts = np.stack([u.ravel(), v.ravel()], axis=1)[:, None, :]
    xy = cv2.undistortPoints(pts, K, np.asarray(distortion, np.float64)).reshape(-1, 2)
    d_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)  # z = 1: t is camera depth
    T = np.asarray(T_base_camera, dtype=np.float64)
    d_w = d_cam @ T[:3, :3].T
    o = T[:3, 3]
    best = np.full(d_w.shape[0], np.inf)
    color = np.empty((d_w.shape[0], 3), dtype=np.uint8)
    color[:] = table_color
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (table_z - o[2]) / d_w[:, 2]
        hit = np.isfinite(t) & (t > 0)
        best = np.where(hit, t, best)
        for b in boxes:
            t = (table_z + b.height - o[2]) / d_w[:, 2]
            px, py = o[0] + t * d_w[:, 0], o[1] + t * d_w[:, 1]
            inside = (
                np.isfinite(t) & (t > 0) & (t < best)
                & (np.abs(px - b.x) <= b.size[0] / 2) & (np.abs(py - b.y) <= b.size[1] / 2)
            )
            best = np.where(inside, t, best)
            color[inside] = b.color
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32).reshape(k.height, k.width)
    return color.reshape(k.height, k.width, 3), depth

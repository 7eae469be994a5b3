"""Heightmaps from a real RGB-D frame: undistort (OpenCV), then the shared projection.

The projection itself is :func:`csar_torchrl.envs.heightmap.project_to_heightmap` — the same
code the simulator uses — applied to the undistorted image with a
:class:`~csar_torchrl.envs.camera.PinholeCamera` whose pose is the calibrated camera-to-robot-base
extrinsic. The workspace grid is the robot-base-frame :class:`~csar_torchrl.envs.heightmap.
Workspace` (``z_min`` = the table top).

Invalid depth (0 from the sensor, or pixels the undistortion pulls in from outside the image)
is never turned into a point; cells no valid point lands in are filled from their lowest
observed neighbour (:func:`~csar_torchrl.envs.heightmap.fill_holes`), and any cell still empty
reads as table height 0 with black colour. The observation never contains NaN.
"""

from __future__ import annotations

import numpy as np

from csar_torchrl.envs.camera import CameraPose, PinholeCamera
from csar_torchrl.envs.heightmap import Workspace, project_to_heightmap
from csar_torchrl.envs.real.drivers.lens import undistort_image
from csar_torchrl.envs.real.interfaces import RGBDFrame
from csar_torchrl.envs.suction_env import Heightmaps


class RealHeightmapProjector:
    """Turns :class:`RGBDFrame` s into the paper's colour and depth heightmaps.

    Args:
        T_base_camera: 4x4 camera-to-robot-base transform (OpenCV camera frame), from
            :mod:`csar_torchrl.envs.real.calibration`.
        workspace: the heightmap grid in the robot base frame.

    Keyword Args:
        undistort: remove lens distortion first (default True).
        fill: fill unobserved cells with the shared
            :func:`~csar_torchrl.envs.heightmap.fill_holes` (default True, as in the sim);
            with ``False`` they read as height 0 and black.
        near, far: depth range (metres) accepted as valid.

    Examples:
        >>> from csar_torchrl.envs.real.drivers.cameras import StaticCamera
        >>> cam = StaticCamera()
        >>> proj = RealHeightmapProjector(cam.T_base_camera, cam.workspace)
        >>> maps = proj(cam.capture())
        >>> maps.color.shape, maps.depth.dtype
        ((3, 64, 64), dtype('float32'))
    """

    def __init__(
        self,
        T_base_camera,
        workspace: Workspace,
        *,
        undistort: bool = True,
        fill: bool = True,
        near: float = 0.05,
        far: float = 3.0,
    ):
        T = np.asarray(T_base_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_base_camera must be 4x4, got {T.shape}; load a calibration file.")
        self.T_base_camera = T
        self.pose = CameraPose.from_matrix(T)
        self.workspace = workspace
        self.undistort = bool(undistort)
        self.fill = bool(fill)
        self.near, self.far = float(near), float(far)

    def undistorted(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
        """``(color, depth)`` with lens distortion removed (same camera matrix)."""
        color, depth = frame.color, np.asarray(frame.depth, dtype=np.float32)
        depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        if self.undistort:
            K = frame.intrinsics.matrix
            color = undistort_image(color, K, frame.distortion)
            depth = undistort_image(depth, K, frame.distortion, depth=True)
        return color, depth

    def __call__(self, frame: RGBDFrame) -> Heightmaps:
        """Undistort, back-project with the extrinsic, keep the highest point per cell."""
        color, depth = self.undistorted(frame)
        camera = PinholeCamera(frame.intrinsics, self.pose, near=self.near, far=self.far)
        c, d = project_to_heightmap(color, depth, camera, self.workspace, fill=self.fill)
        return Heightmaps(color=c, depth=np.nan_to_num(d, nan=0.0))

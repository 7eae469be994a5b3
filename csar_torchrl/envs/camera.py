"""Pinhole camera models as plain data: intrinsics, pose, and their projections.

Conventions (the same as OpenCV, so calibration results drop in unchanged):

- Camera frame: x right, y down, z forward (optical axis). Pixel ``(u, v)``: ``u`` is the
  column, ``v`` the row; pixel *centres* sit at integer coordinates.
- ``CameraPose`` is the camera-to-world transform ``T_wc``: a point ``p_c`` in the camera frame
  is ``R @ p_c + t`` in the world frame.
- Depth images are the metric z coordinate in the camera frame (not the ray length).

The real-robot environment adds lens distortion on top of :class:`CameraIntrinsics`; the
simulator renders ideal pinhole images. :func:`opengl_projection_matrix` and
:func:`opengl_view_matrix` turn these configs into the matrices PyBullet's renderer takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CameraIntrinsics",
    "CameraPose",
    "PinholeCamera",
    "opengl_projection_matrix",
    "opengl_view_matrix",
    "depth_buffer_to_metric",
]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an image ``width`` x ``height`` pixels.

    Args:
        width: image width in pixels.
        height: image height in pixels.
        fx: focal length along x, in pixels.
        fy: focal length along y, in pixels.
        cx: principal point column (pixel centres at integers).
        cy: principal point row.

    Examples:
        >>> k = CameraIntrinsics.from_fov(640, 480, fov_y_deg=56.0)
        >>> k.matrix.shape
        (3, 3)
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(
                f"Camera image size must be positive, got {self.width}x{self.height}; "
                "pass width and height in pixels, e.g. 640 and 480."
            )
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(
                f"Focal lengths must be positive, got fx={self.fx}, fy={self.fy}; "
                "pass them in pixels (e.g. fx=fy=450 for a 640x480 image)."
            )

    @classmethod
    def from_fov(cls, width: int, height: int, *, fov_y_deg: float) -> CameraIntrinsics:
        """Square pixels, centred principal point, vertical field of view ``fov_y_deg``."""
        if not 0.0 < fov_y_deg < 180.0:
            raise ValueError(f"fov_y_deg must be in (0, 180), got {fov_y_deg}.")
        f = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix ``K``."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )


def _rotation_from_look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    z = target - eye
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise ValueError("Camera eye and target coincide; place the camera away from its target.")
    z = z / norm
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(
            "Camera 'up' vector is parallel to the viewing direction; pass another up vector "
            "(for a top-down camera use up=(-1, 0, 0) or (0, 1, 0))."
        )
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True)
class CameraPose:
    """Camera-to-world rigid transform (OpenCV camera frame).

    Args:
        position: camera centre in world coordinates, metres.
        rotation: 3x3 rotation whose columns are the camera x, y, z axes in the world frame.

    Examples:
        >>> pose = CameraPose.look_at((0.45, 0.0, 0.6), (0.45, 0.0, 0.0), up=(-1.0, 0.0, 0.0))
        >>> pose.matrix.shape
        (4, 4)
    """

    position: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...] = field(
        default=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    )

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError(
                "CameraPose.rotation must be a 3x3 orthonormal matrix; build poses with "
                "CameraPose.look_at(eye, target, up) or CameraPose.from_matrix(T)."
            )
        object.__setattr__(self, "position", tuple(float(v) for v in self.position))
        object.__setattr__(self, "rotation", tuple(tuple(float(v) for v in row) for row in r))

    @classmethod
    def look_at(cls, eye, target, *, up=(0.0, 0.0, 1.0)) -> CameraPose:
        """A camera at ``eye`` whose optical axis points at ``target``; image rows run along
        ``-up`` (``up`` is where the top of the image points)."""
        eye = np.asarray(eye, dtype=np.float64)
        r = _rotation_from_look_at(eye, np.asarray(target, np.float64), np.asarray(up, np.float64))
        # OpenCV y points down the image, so the camera y axis is -up (projected).
        return cls(tuple(eye), tuple(map(tuple, r)))

    @classmethod
    def from_matrix(cls, matrix) -> CameraPose:
        """From a 4x4 camera-to-world homogeneous transform."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"Expected a 4x4 camera-to-world matrix, got shape {m.shape}.")
        return cls(tuple(m[:3, 3]), tuple(map(tuple, m[:3, :3])))

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 camera-to-world transform ``T_wc``."""
        m = np.eye(4)
        m[:3, :3] = np.asarray(self.rotation)
        m[:3, 3] = np.asarray(self.position)
        return m


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal RGB-D pinhole camera: intrinsics, pose and depth clipping planes.

    Args:
        intrinsics: the :class:`CameraIntrinsics`.
        pose: the :class:`CameraPose` (camera to world).
        near: near clipping distance (metres) used by renderers.
        far: far clipping distance (metres).

    Examples:
        >>> cam = PinholeCamera.top_down(center=(0.45, 0.0), height=0.6)
        >>> u, v, z = cam.project(np.array([[0.45, 0.0, 0.0]]))
        >>> bool(abs(u[0] - cam.intrinsics.cx) < 1e-6 and abs(z[0] - 0.6) < 1e-9)
        True
    """

    intrinsics: CameraIntrinsics
    pose: CameraPose
    near: float = 0.05
    far: float = 3.0

    def __post_init__(self) -> None:
        if not 0.0 < self.near < self.far:
            raise ValueError(
                f"Need 0 < near < far for the clipping planes, got near={self.near}, "
                f"far={self.far}."
            )

    @classmethod
    def top_down(
        cls,
        *,
        center: tuple[float, float],
        height: float,
        width_px: int = 640,
        height_px: int = 480,
        fov_y_deg: float = 56.0,
        near: float = 0.05,
        far: float = 3.0,
    ) -> PinholeCamera:
        """A camera ``height`` metres above ``center`` looking straight down, image top towards
        world ``+x`` (so the long image side spans world ``y``)."""
        cx, cy = center
        pose = CameraPose.look_at((cx, cy, height), (cx, cy, 0.0), up=(1.0, 0.0, 0.0))
        k = CameraIntrinsics.from_fov(width_px, height_px, fov_y_deg=fov_y_deg)
        return cls(k, pose, near=near, far=far)

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points ``[N, 3]`` -> pixel columns ``u``, rows ``v`` and camera depth ``z``."""
        t = self.pose.matrix
        pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        pc = (pts - t[:3, 3]) @ t[:3, :3]  # R^T (p - t)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.intrinsics.fx * pc[:, 0] / z + self.intrinsics.cx
            v = self.intrinsics.fy * pc[:, 1] / z + self.intrinsics.cy
        return u, v, z

    def sees(self, points_world: np.ndarray) -> np.ndarray:
        """Boolean per point: in front of the camera, within the clip range and inside the
        image."""
        u, v, z = self.project(points_world)
        k = self.intrinsics
        return (
            (z > self.near)
            & (z < self.far)
            & (u >= -0.5)
            & (u <= k.width - 0.5)
            & (v >= -0.5)
            & (v <= k.height - 0.5)
        )


def opengl_projection_matrix(intrinsics: CameraIntrinsics, near: float, far: float) -> np.ndarray:
    """4x4 OpenGL projection matrix reproducing ``intrinsics`` (image row 0 at the top)."""
    w, h = intrinsics.width, intrinsics.height
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * intrinsics.fx / w
    p[1, 1] = 2.0 * intrinsics.fy / h
    # +0.5: OpenCV puts pixel centres at integers, OpenGL at half-integers.
    p[0, 2] = 1.0 - 2.0 * (intrinsics.cx + 0.5) / w
    p[1, 2] = 2.0 * (intrinsics.cy + 0.5) / h - 1.0
    p[2, 2] = -(far + near) / (far - near)
    p[2, 3] = -2.0 * far * near / (far - near)
    p[3, 2] = -1.0
    return p


def opengl_view_matrix(pose: CameraPose) -> np.ndarray:
    """4x4 world-to-OpenGL-camera matrix (OpenGL camera: x right, y up, looking along -z)."""
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    return flip @ np.linalg.inv(pose.matrix)


def depth_buffer_to_metric(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL perspective depth buffer values in [0, 1] -> metric camera z (metres)."""
    buffer = np.asarray(buffer, dtype=np.float64)
    return far * near / (far - (far - near) * buffer)

"""The camera calibration file :class:`RealUR5Env` loads: ``T_base_camera`` and how it was
obtained (:class:`CameraCalibration`).

A :class:`CameraCalibration` JSON file holds the 4x4 ``T_base_camera`` (camera -> robot base,
OpenCV camera frame) plus the intrinsics and distortion used; :meth:`CameraCalibration.load`
checks every number of it. The ``csar-calibrate`` command
(:mod:`~csar_torchrl.envs.real.tools.calibrate_cli`) writes it with the ArUco procedures of
:mod:`~csar_torchrl.envs.real.tools.calibrate`.
"""

from __future__ import annotations

import json
import math
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from csar_torchrl.atomic_io import atomic_write
from csar_torchrl.envs.camera import CameraIntrinsics
from csar_torchrl.envs.real.interfaces import intrinsics_from_dict, intrinsics_to_dict
from csar_torchrl.envs.real.se3 import matrix_to_pose
from csar_torchrl.json_files import read_json

__all__ = ["CameraCalibration"]


#: the camera may be at most this far from the robot base (metres): farther is a unit error
MAX_CAMERA_DISTANCE = 10.0
#: image sides and focal lengths a real RGB-D camera has (pixels)
MAX_IMAGE_SIDE = 16384
MAX_FOCAL_PX = 1e5
#: a calibration file is about 1 kB
MAX_CALIBRATION_BYTES = 1 << 20


def checked_rigid_transform(T, name: str) -> np.ndarray:
    """``T`` as a finite 4x4 rigid transform (a rotation with det +1, bottom row ``0 0 0 1``,
    translation within :data:`MAX_CAMERA_DISTANCE`), else ``ValueError`` naming ``name``.

    Examples:
        >>> checked_rigid_transform(np.eye(4), "T").shape
        (4, 4)
        >>> T = np.eye(4); T[3] = 1
        >>> try:
        ...     checked_rigid_transform(T, "T_base_camera")
        ... except ValueError as err:
        ...     print(str(err).split(":")[0])
        T_base_camera is not a rigid 4x4 transform
    """
    try:
        T = np.array(T, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise ValueError(f"{name} is not a rigid 4x4 transform: not numbers ({err}).") from err
    problem = None
    if T.shape != (4, 4):
        problem = f"shape {T.shape}, not (4, 4)"
    elif not np.all(np.isfinite(T)):
        problem = "it holds NaN or infinite values"
    elif not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        problem = f"its bottom row is {T[3].tolist()}, not [0, 0, 0, 1]"
    elif not (np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5)
              and np.linalg.det(T[:3, :3]) > 0):
        problem = "its rotation is not orthonormal with determinant +1"
    elif not (np.max(np.abs(T[:3, 3])) <= MAX_CAMERA_DISTANCE  # no overflow in the norm
              and np.linalg.norm(T[:3, 3]) <= MAX_CAMERA_DISTANCE):
        problem = (f"its translation {T[:3, 3].tolist()} puts the camera more than "
                   f"{MAX_CAMERA_DISTANCE:g} m from the robot base (metres expected)")
    if problem is not None:
        raise ValueError(f"{name} is not a rigid 4x4 transform: {problem}; recalibrate "
                         "(csar-calibrate) or fix the file.")
    return T


@dataclass
class CameraCalibration:
    """``T_base_camera`` (camera -> robot base, OpenCV camera frame) and how it was obtained."""

    T_base_camera: np.ndarray
    intrinsics: CameraIntrinsics | None = None
    distortion: np.ndarray | None = None
    method: str = "manual"
    reprojection_error_px: float | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.T_base_camera = checked_rigid_transform(self.T_base_camera, "T_base_camera")
        if self.intrinsics is not None:
            k = self.intrinsics
            values = (k.width, k.height, k.fx, k.fy, k.cx, k.cy)
            if not (all(isinstance(v, numbers.Real) and math.isfinite(v) for v in values)
                    and 0 < k.width <= MAX_IMAGE_SIDE and 0 < k.height <= MAX_IMAGE_SIDE
                    and 0 < k.fx <= MAX_FOCAL_PX and 0 < k.fy <= MAX_FOCAL_PX
                    and abs(k.cx) <= MAX_IMAGE_SIDE and abs(k.cy) <= MAX_IMAGE_SIDE):
                raise ValueError(
                    f"CameraCalibration intrinsics {k} are not a camera's: width/height in "
                    f"(0, {MAX_IMAGE_SIDE}] px, fx/fy in (0, {MAX_FOCAL_PX:g}] px, cx/cy finite "
                    "and within the image's range; recalibrate the camera."
                )
        if self.distortion is not None:
            dist = np.asarray(self.distortion, dtype=np.float64).reshape(-1)
            if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
                raise ValueError(
                    f"CameraCalibration distortion must be 4, 5, 8, 12 or 14 finite OpenCV "
                    f"coefficients, got {np.asarray(self.distortion).tolist()}; recalibrate."
                )
            self.distortion = dist
        err = self.reprojection_error_px
        if err is not None and not (isinstance(err, numbers.Real) and 0 <= err < math.inf):
            raise ValueError(f"CameraCalibration reprojection_error_px must be None or a "
                             f"finite number >= 0, got {err!r}.")

    def to_dict(self) -> dict:
        d = {
            "T_base_camera": np.asarray(self.T_base_camera, dtype=float).tolist(),
            "pose_base_camera": matrix_to_pose(self.T_base_camera).tolist(),
            "method": self.method,
            "reprojection_error_px": self.reprojection_error_px,
            "meta": self.meta,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        if self.intrinsics is not None:
            d["intrinsics"] = intrinsics_to_dict(self.intrinsics, self.distortion)
        return d

    def save(self, path) -> Path:
        """Write JSON atomically (temp file in the same folder, fsync, ``os.replace``)."""
        return atomic_write(
            path, lambda f: json.dump(self.to_dict(), f, indent=2), binary=False
        )

    @classmethod
    def load(cls, path) -> CameraCalibration:
        """Read a file written by :meth:`save` (clear error if missing or malformed)."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(
                f"calibration file {path} not found; create it with `csar-calibrate board ...` "
                "or `csar-calibrate hand-eye ...` (see README.md, section Running on a real UR5)."
            )
        d = read_json(path, max_bytes=MAX_CALIBRATION_BYTES, what="camera calibration")
        if not isinstance(d, dict) or "T_base_camera" not in d:
            raise ValueError(f"calibration file {path} is malformed (no T_base_camera); "
                             "recalibrate.")
        try:
            checked_rigid_transform(d["T_base_camera"], "T_base_camera")
        except ValueError as err:
            raise ValueError(f"calibration file {path}: {err}") from err
        try:
            k, dist = (intrinsics_from_dict(d["intrinsics"]) if "intrinsics" in d
                       else (None, None))
            return cls(np.asarray(d["T_base_camera"], dtype=np.float64), k, dist,
                       str(d.get("method", "manual")), d.get("reprojection_error_px"),
                       dict(d.get("meta", {})))
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise ValueError(f"calibration file {path} is malformed ({err}); recalibrate.") \
                from err

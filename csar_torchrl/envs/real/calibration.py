"""Camera-to-robot calibration with ArUco markers, saved to a file :class:`RealUR5Env` loads.

Two methods, both OpenCV:

* **Board on the table** (:func:`calibrate_from_board`): an ArUco grid board lies at a known
  pose ``T_base_board`` in the robot base frame (touch two of its corners with the TCP to
  measure it). ``cv2.aruco.ArucoDetector`` finds the markers, ``board.matchImagePoints`` pairs
  them with the board geometry, ``cv2.solvePnP`` gives ``T_camera_board``, and
  ``T_base_camera = T_base_board @ inv(T_camera_board)``.
* **Marker on the tool, eye-to-hand** (:func:`calibrate_hand_eye`): the robot shows a board
  fixed to its tool to the static camera from N poses; ``cv2.calibrateHandEye`` is given the
  *inverted* robot poses (base -> gripper) with the board poses in the camera (target ->
  camera) and then returns camera -> base, i.e. ``T_base_camera`` (the standard eye-to-hand use
  of the eye-in-hand solver).

The result is a :class:`CameraCalibration` JSON file (4x4 ``T_base_camera`` plus the intrinsics
and distortion used). The ``csar-calibrate`` command wraps all of this; see ``--help`` and
README.md ("Running on a real UR5").
"""

from __future__ import annotations

import argparse
import json
import math
import numbers
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from csar_torchrl.atomic_io import atomic_write
from csar_torchrl.envs.camera import CameraIntrinsics
from csar_torchrl.envs.real.interfaces import intrinsics_from_dict, intrinsics_to_dict
from csar_torchrl.envs.real.lens import distort_image
from csar_torchrl.envs.real.se3 import (
    invert_transform,
    matrix_to_pose,
    pose_to_matrix,
    rotation_angle_between,
)
from csar_torchrl.json_files import read_json

__all__ = [
    "BoardSpec",
    "CameraCalibration",
    "calibrate_from_board",
    "calibrate_hand_eye",
    "detect_board_pose",
    "render_board_view",
    "main",
]


# ---------------------------------------------------------------------------- the result file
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


# ---------------------------------------------------------------------------- the board
@dataclass(frozen=True)
class BoardSpec:
    """An ArUco grid board: ``cols`` x ``rows`` markers of side ``marker_length`` (metres,
    including the black border), ``marker_separation`` apart, from ``dictionary``."""

    cols: int = 5
    rows: int = 4
    marker_length: float = 0.04
    marker_separation: float = 0.01
    dictionary: str = "DICT_4X4_50"

    def aruco_dictionary(self):
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50).")
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def board(self):
        """The ``cv2.aruco.GridBoard`` (board frame: x right, y down the printed face, z into
        it, origin at the first marker's outer corner)."""
        return cv2.aruco.GridBoard((self.cols, self.rows), self.marker_length,
                                   self.marker_separation, self.aruco_dictionary())

    @property
    def size(self) -> tuple[float, float]:
        """Printed extent ``(width, height)`` in metres."""
        w = self.cols * self.marker_length + (self.cols - 1) * self.marker_separation
        h = self.rows * self.marker_length + (self.rows - 1) * self.marker_separation
        return w, h

    def image(self, px_per_m: float = 4000.0, margin_m: float = 0.01) -> np.ndarray:
        """A printable board image (print at exactly ``px_per_m`` pixels per metre)."""
        w, h = self.size
        size = (int(round((w + 2 * margin_m) * px_per_m)),
                int(round((h + 2 * margin_m) * px_per_m)))
        return self.board().generateImage(size, marginSize=int(round(margin_m * px_per_m)),
                                          borderBits=1)


def _detector(spec: BoardSpec):
    params = cv2.aruco.DetectorParameters()
    # sub-pixel corners with a window of up to half a marker: on rendered 1280x720 views with
    # 1 px noise this gave ~0.2 px reprojection RMS (CORNER_REFINE_CONTOUR ~0.6 px; APRILTAG
    # ~0.15 px but ~20x slower)
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.relativeCornerRefinmentWinSize = 0.5  # (sic: OpenCV's spelling)
    params.cornerRefinementWinSize = 10
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    return cv2.aruco.ArucoDetector(spec.aruco_dictionary(), params)


def detect_board_pose(image: np.ndarray, K, dist, spec: BoardSpec, *, min_markers: int = 4):
    """Find the board in ``image``; return ``(T_camera_board 4x4, n_markers, rms_px)``.

    Raises:
        ValueError: fewer than ``min_markers`` markers were found.
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    corners, ids, _ = _detector(spec).detectMarkers(gray)
    n = 0 if ids is None else len(ids)
    if n < min_markers:
        raise ValueError(
            f"only {n} ArUco markers of the {spec.cols}x{spec.rows} {spec.dictionary} board "
            f"were found (need {min_markers}); make the whole board visible, well lit and in "
            "focus, and check the dictionary."
        )
    obj, img = spec.board().matchImagePoints(corners, ids)
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise ValueError("cv2.solvePnP failed on the detected board corners.")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, 1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T, n, rms


def calibrate_from_board(
    image: np.ndarray, intrinsics: CameraIntrinsics, distortion, T_base_board, spec: BoardSpec
) -> CameraCalibration:
    """Extrinsic from one view of a board lying at the known pose ``T_base_board``."""
    T_cb, n, rms = detect_board_pose(image, intrinsics.matrix, distortion, spec)
    T = np.asarray(T_base_board, np.float64) @ invert_transform(T_cb)
    return CameraCalibration(T, intrinsics, np.asarray(distortion, np.float64), "board", rms,
                             {"markers": n, "board": spec.__dict__})


def calibrate_hand_eye(
    T_base_tool_list, images, intrinsics: CameraIntrinsics, distortion, spec: BoardSpec, *,
    method: int = cv2.CALIB_HAND_EYE_PARK,
) -> CameraCalibration:
    """Eye-to-hand: a board fixed to the tool, seen by a static camera from several poses.

    Args:
        T_base_tool_list: the robot's TCP transforms (base <- tool), one per image.
        images: the camera images taken at those poses.
        intrinsics, distortion: the camera's colour intrinsics.
        spec: the board.

    Keyword Args:
        method: a ``cv2.CALIB_HAND_EYE_*`` solver.

    Returns:
        the :class:`CameraCalibration`; ``meta["T_tool_board"]`` is the board's pose on the tool.
    """
    R_b2g, t_b2g, R_t2c, t_t2c = [], [], [], []
    used = 0
    rms_all = []
    for T_bt, img in zip(T_base_tool_list, images, strict=True):
        try:
            T_cb, _, rms = detect_board_pose(img, intrinsics.matrix, distortion, spec)
        except ValueError:
            continue
        T_tb = invert_transform(np.asarray(T_bt, np.float64))  # base -> gripper (inverted)
        R_b2g.append(T_tb[:3, :3])
        t_b2g.append(T_tb[:3, 3:4])
        R_t2c.append(T_cb[:3, :3])
        t_t2c.append(T_cb[:3, 3:4])
        rms_all.append(rms)
        used += 1
    if used < 3:
        raise ValueError(
            f"hand-eye calibration needs the board in at least 3 views (got {used}); use 10-20 "
            "poses with rotations about different axes."
        )
    R, t = cv2.calibrateHandEye(R_b2g, t_b2g, R_t2c, t_t2c, method=method)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t.ravel()
    # board on the tool, averaged over views: T_tool_board = inv(T_base_tool) T_base_cam T_cam_board
    T_tool_board = invert_transform(np.asarray(T_base_tool_list[0], np.float64)) @ T @ (
        _assemble(R_t2c[0], t_t2c[0]))
    return CameraCalibration(T, intrinsics, np.asarray(distortion, np.float64), "hand-eye",
                             float(np.mean(rms_all)),
                             {"views": used, "board": spec.__dict__,
                              "T_tool_board": T_tool_board.tolist()})


def _assemble(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    return T


def transform_error(T_a, T_b) -> tuple[float, float]:
    """``(translation error metres, rotation error degrees)`` between two transforms."""
    dt = float(np.linalg.norm(np.asarray(T_a)[:3, 3] - np.asarray(T_b)[:3, 3]))
    dr = float(np.degrees(rotation_angle_between(np.asarray(T_a)[:3, :3],
                                                 np.asarray(T_b)[:3, :3])))
    return dt, dr


# ---------------------------------------------------------------------------- synthetic views
def render_board_view(
    spec: BoardSpec, intrinsics: CameraIntrinsics, distortion, T_camera_board, *,
    background: int = 110, supersample: int = 2,
) -> np.ndarray:
    """Render what the camera sees of the board (grey uint8 image), for tests and self-checks.

    Each marker bitmap is warped onto its projected corners (the corners' order matches
    ``cv2.aruco`` detection), rendered ``supersample`` x larger and area-downsampled, then the
    lens distortion is applied with :func:`~csar_torchrl.envs.real.lens.distort_image`.
    """
    s = int(supersample)
    k = intrinsics
    W, H = k.width * s, k.height * s
    Ks = np.array([[k.fx * s, 0, k.cx * s + (s - 1) / 2], [0, k.fy * s, k.cy * s + (s - 1) / 2],
                   [0, 0, 1.0]])
    T = np.asarray(T_camera_board, np.float64)
    rvec, tvec = cv2.Rodrigues(T[:3, :3])[0], T[:3, 3]
    canvas = np.full((H, W), background, np.uint8)
    board = spec.board()
    w, h = spec.size
    pad = spec.marker_separation
    outline = np.array([[-pad, -pad, 0], [w + pad, -pad, 0], [w + pad, h + pad, 0],
                        [-pad, h + pad, 0]], np.float64)
    poly, _ = cv2.projectPoints(outline, rvec, tvec, Ks, None)
    cv2.fillConvexPoly(canvas, np.round(poly.reshape(-1, 2) * 16).astype(np.int32), 255,
                       lineType=cv2.LINE_AA, shift=4)
    side = 240
    src = np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5],
                    [-0.5, side - 0.5]], np.float32)
    dictionary = spec.aruco_dictionary()
    for corners, mid in zip(board.getObjPoints(), board.getIds().ravel(), strict=True):
        marker = cv2.aruco.generateImageMarker(dictionary, int(mid), side, borderBits=1)
        dst, _ = cv2.projectPoints(np.asarray(corners, np.float64), rvec, tvec, Ks, None)
        dst = dst.reshape(4, 2)
        x0, y0 = np.maximum(np.floor(dst.min(0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(dst.max(0)).astype(int) + 3, (W, H))
        if x1 <= x0 or y1 <= y0:
            continue
        Hm = cv2.getPerspectiveTransform(src, (dst - [x0, y0]).astype(np.float32))
        roi = canvas[y0:y1, x0:x1]  # a view: warping into it paints the canvas
        cv2.warpPerspective(marker, Hm, (x1 - x0, y1 - y0), dst=roi, flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_TRANSPARENT)
    img = cv2.resize(canvas, (k.width, k.height), interpolation=cv2.INTER_AREA) if s > 1 else canvas
    return distort_image(img, k.matrix, distortion)


def synthetic_hand_eye_check(
    *, seed: int = 0, n_views: int = 12, noise_px: float = 0.0,
    intrinsics: CameraIntrinsics | None = None, distortion=(0.1, -0.05, 0.001, -0.001, 0.0),
) -> tuple[CameraCalibration, np.ndarray]:
    """Render a board on the tool from ``n_views`` poses seen by a camera at a known pose, run
    :func:`calibrate_hand_eye`; returns ``(calibration, T_base_camera_true)``."""
    rng = np.random.default_rng(seed)
    k = intrinsics or CameraIntrinsics.from_fov(1280, 720, fov_y_deg=59.0)
    T_bc = pose_to_matrix([0.45 + rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.75,
                           math.pi + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                           rng.uniform(-0.2, 0.2)])
    spec = BoardSpec(cols=3, rows=3, marker_length=0.03, marker_separation=0.006)
    w, h = spec.size
    T_tool_board = pose_to_matrix([-w / 2, -h / 2 + 0.04, -0.03, 0.05, -0.04, 0.1])
    poses, images = [], []
    for _ in range(n_views * 3):
        if len(poses) == n_views:
            break
        p = [rng.uniform(0.35, 0.55), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.45)]
        rv = cv2.Rodrigues(
            pose_to_matrix([0, 0, 0, math.pi, 0, 0])[:3, :3]
            @ cv2.Rodrigues(np.array([rng.uniform(-0.45, 0.45), rng.uniform(-0.45, 0.45),
                                      rng.uniform(-1.0, 1.0)]))[0]
        )[0].ravel()
        T_bt = pose_to_matrix(np.concatenate([p, rv]))
        T_cb = invert_transform(T_bc) @ T_bt @ T_tool_board
        if T_cb[2, 2] <= 0.2:  # printed face turned away from the camera
            continue
        img = render_board_view(spec, k, distortion, T_cb)
        if noise_px > 0:
            img = np.clip(img + rng.normal(0, noise_px, img.shape), 0, 255).astype(np.uint8)
        poses.append(T_bt)
        images.append(img)
    calib = calibrate_hand_eye(poses, images, k, distortion, spec)
    return calib, T_bc


# ---------------------------------------------------------------------------- CLI
def _camera_from_args(args):
    from csar_torchrl.envs.real import cameras

    if args.camera == "kinect":
        return cameras.AzureKinectCamera()
    if args.camera == "realsense":
        return cameras.RealSenseCamera()
    if args.camera == "replay":
        if not args.replay_dir:
            raise SystemExit("--camera replay needs --replay-dir DIR (frames from record_frames).")
        return cameras.ReplayCamera(args.replay_dir)
    raise SystemExit(f"unknown camera {args.camera!r}")


def _board_from_args(args) -> BoardSpec:
    return BoardSpec(args.cols, args.rows, args.marker_length, args.marker_separation,
                     args.dictionary)


def _cmd_board_image(args) -> int:
    spec = _board_from_args(args)
    img = spec.image(px_per_m=args.px_per_mm * 1000.0)
    cv2.imwrite(str(args.output), img)
    w, h = spec.size
    print(f"wrote {args.output}: {spec.cols}x{spec.rows} {spec.dictionary} markers, "
          f"{w * 1000:.0f} x {h * 1000:.0f} mm; print at {args.px_per_mm} px/mm and check the "
          f"marker side measures {spec.marker_length * 1000:.1f} mm.")
    return 0


def _cmd_board(args) -> int:
    spec = _board_from_args(args)
    cam = _camera_from_args(args)
    try:
        frame = cam.capture()
    finally:
        cam.close()
    calib = calibrate_from_board(frame.color, frame.intrinsics, frame.distortion,
                                 pose_to_matrix(args.board_pose), spec)
    calib.save(args.output)
    print(f"saved {args.output}: camera at {np.round(calib.T_base_camera[:3, 3], 4).tolist()} "
          f"(reprojection {calib.reprojection_error_px:.3f} px, {calib.meta['markers']} markers)")
    return 0


def _cmd_hand_eye(args) -> int:
    from csar_torchrl.envs.real.safety import SafetyLayer, SafetyLimits
    from csar_torchrl.envs.real.ur_arm import URRTDEArm

    spec = _board_from_args(args)
    poses = json.loads(Path(args.poses).read_text())
    if not isinstance(poses, list) or len(poses) < 3:
        raise SystemExit("--poses must be a JSON list of >= 3 TCP poses [x, y, z, rx, ry, rz].")
    # calibration poses tilt the tool: only the orientation limit is relaxed
    limits = SafetyLimits(orientation_tolerance=math.radians(args.max_tilt_deg))
    arm = SafetyLayer(URRTDEArm(args.robot_ip), limits=limits, dry_run=args.dry_run)
    cam = _camera_from_args(args)
    T_list, images = [], []
    try:
        for pose in poses:
            arm.move_linear(pose, speed=0.1, acceleration=0.3)
            time.sleep(args.settle)
            frame = cam.capture()
            T_list.append(pose_to_matrix(arm.get_tcp_pose()))
            images.append(frame.color)
    finally:
        cam.close()
        arm.close()
    if args.dry_run:
        print(f"dry run: {len(arm.command_log)} moves checked and logged, nothing sent.")
        return 0
    calib = calibrate_hand_eye(T_list, images, frame.intrinsics, frame.distortion, spec)
    calib.save(args.output)
    print(f"saved {args.output} from {calib.meta['views']} views "
          f"(mean reprojection {calib.reprojection_error_px:.3f} px)")
    return 0


def _cmd_synthetic(args) -> int:
    calib, T_true = synthetic_hand_eye_check(seed=args.seed, n_views=args.views)
    dt, dr = transform_error(calib.T_base_camera, T_true)
    print(f"synthetic hand-eye: {calib.meta['views']} views, error {dt * 1000:.3f} mm, "
          f"{dr:.4f} deg")
    if args.output:
        calib.save(args.output)
        print(f"saved {args.output}")
    return 0 if (dt < 0.002 and dr < 0.5) else 1


def _cmd_show(args) -> int:
    calib = CameraCalibration.load(args.file)
    print(json.dumps(calib.to_dict(), indent=2))
    return 0


def _bounded_float(name: str, lo: float, hi: float, *, lo_open: bool = False):
    """An argparse ``type``: a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``);
    NaN, inf and anything outside are rejected with a message naming the option."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        above = v > lo if lo_open else v >= lo
        if not (above and v <= hi):  # NaN fails both comparisons
            bracket = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(
                f"{name} must be a finite number in {bracket}{lo:g}, {hi:g}], got {text!r}"
            )
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="csar-calibrate",
        description="Camera-to-robot calibration for RealUR5Env with ArUco markers (OpenCV).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def board_args(p):
        p.add_argument("--cols", type=int, default=5)
        p.add_argument("--rows", type=int, default=4)
        p.add_argument("--marker-length", type=float, default=0.04, help="metres")
        p.add_argument("--marker-separation", type=float, default=0.01, help="metres")
        p.add_argument("--dictionary", default="DICT_4X4_50")

    def camera_args(p):
        p.add_argument("--camera", choices=["kinect", "realsense", "replay"], default="kinect")
        p.add_argument("--replay-dir", default=None)

    p = sub.add_parser("board-image", help="write a printable ArUco board image")
    board_args(p)
    p.add_argument("--px-per-mm", type=float, default=10.0)
    p.add_argument("--output", type=Path, default=Path("aruco_board.png"))
    p.set_defaults(fn=_cmd_board_image)

    p = sub.add_parser("board", help="extrinsic from a board lying at a known pose")
    board_args(p)
    camera_args(p)
    p.add_argument("--board-pose", type=_bounded_float("--board-pose", -10.0, 10.0), nargs=6,
                   required=True,
                   metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="board frame in the robot base frame (UR pose)")
    p.add_argument("--output", type=Path, default=Path("camera_calibration.json"))
    p.set_defaults(fn=_cmd_board)

    p = sub.add_parser("hand-eye", help="eye-to-hand with a board on the tool (moves the robot)")
    board_args(p)
    camera_args(p)
    p.add_argument("--robot-ip", required=True)
    p.add_argument("--poses", required=True, help="JSON list of TCP poses to visit")
    p.add_argument("--max-tilt-deg", type=_bounded_float("--max-tilt-deg", 0.0, 90.0,
                                                         lo_open=True), default=40.0,
                   help="largest tool tilt from top-down the safety layer allows (0, 90]")
    p.add_argument("--settle", type=_bounded_float("--settle", 0.0, 60.0), default=0.5,
                   help="seconds before each capture")
    p.add_argument("--dry-run", action="store_true", help="check and log moves, send nothing")
    p.add_argument("--output", type=Path, default=Path("camera_calibration.json"))
    p.set_defaults(fn=_cmd_hand_eye)

    p = sub.add_parser("synthetic", help="self-check on rendered views of a known set-up")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--output", type=Path, default=None)
    p.set_defaults(fn=_cmd_synthetic)

    p = sub.add_parser("show", help="print a calibration file")
    p.add_argument("file", type=Path)
    p.set_defaults(fn=_cmd_show)
    return parser


def main(argv=None) -> int:
    """Entry point of ``csar-calibrate``."""
    args = build_parser().parse_args(argv)
    return int(args.fn(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

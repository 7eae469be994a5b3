"""Camera-to-robot calibration with ArUco markers, saved to the file :class:`RealUR5Env` loads.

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

The result is a :class:`~csar_torchrl.envs.real.calibration.CameraCalibration` JSON file (4x4
``T_base_camera`` plus the intrinsics and distortion used). The ``csar-calibrate`` command
(:mod:`~csar_torchrl.envs.real.tools.calibrate_cli`) wraps all of this; see ``--help`` and
README.md ("Running on a real UR5").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from csar_torchrl.envs.camera import CameraIntrinsics
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.drivers.lens import distort_image
from csar_torchrl.envs.real.se3 import invert_transform, pose_to_matrix, rotation_angle_between

__all__ = [
    "BoardSpec",
    "calibrate_from_board",
    "calibrate_hand_eye",
    "detect_board_pose",
    "render_board_view",
]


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


def render_board_view(
    spec: BoardSpec, intrinsics: CameraIntrinsics, distortion, T_camera_board, *,
    background: int = 110, supersample: int = 2,
) -> np.ndarray:
    """Render what the camera sees of the board (grey uint8 image), for tests and self-checks.

    Each marker bitmap is warped onto its projected corners (the corners' order matches
    ``cv2.aruco`` detection), rendered ``supersample`` x larger and area-downsampled, then the
    lens distortion is applied with :func:`~csar_torchrl.envs.real.drivers.lens.distort_image`.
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

"""Calibration recovers known extrinsics from rendered ArUco views; file and CLI round trips."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from csar_torchrl.envs.camera import CameraIntrinsics
from csar_torchrl.envs.real.calibration import (
    BoardSpec,
    CameraCalibration,
    calibrate_from_board,
    main,
    render_board_view,
    synthetic_hand_eye_check,
    transform_error,
)
from csar_torchrl.envs.real.se3 import invert_transform, pose_to_matrix


@pytest.mark.parametrize("seed", [0, 1])
def test_hand_eye_recovers_known_extrinsic(seed):
    calib, T_true = synthetic_hand_eye_check(seed=seed, n_views=12, noise_px=1.0)
    dt, dr = transform_error(calib.T_base_camera, T_true)
    assert calib.meta["views"] == 12
    assert dt < 0.002 and dr < 0.5, (dt, dr)


def test_board_on_table_recovers_known_extrinsic():
    k = CameraIntrinsics.from_fov(1280, 720, fov_y_deg=59.0)
    dist = np.array([0.12, -0.08, 0.001, -0.0012, 0.01])
    spec = BoardSpec()
    T_base_cam = pose_to_matrix([0.47, 0.03, 0.72, math.pi - 0.06, 0.04, 0.3])
    T_base_board = pose_to_matrix([0.36, -0.08, 0.0, 0.0, 0.0, 0.2])  # lying on the table
    # board z points into the printed face; flip so the face looks up at the camera
    T_base_board = T_base_board @ pose_to_matrix([0, 0, 0, math.pi, 0, 0])
    T_cam_board = invert_transform(T_base_cam) @ T_base_board
    img = render_board_view(spec, k, dist, T_cam_board)
    calib = calibrate_from_board(img, k, dist, T_base_board, spec)
    dt, dr = transform_error(calib.T_base_camera, T_base_cam)
    assert calib.meta["markers"] == spec.cols * spec.rows
    assert dt < 0.002 and dr < 0.5, (dt, dr)
    # ignoring the lens distortion makes it measurably worse: the test sees the lens
    bad = calibrate_from_board(img, k, np.zeros(5), T_base_board, spec)
    assert transform_error(bad.T_base_camera, T_base_cam)[0] > dt


def test_calibration_file_round_trip(tmp_path):
    calib, _ = synthetic_hand_eye_check(seed=2, n_views=6)
    path = calib.save(tmp_path / "calib.json")
    back = CameraCalibration.load(path)
    assert np.allclose(back.T_base_camera, calib.T_base_camera)
    assert back.intrinsics == calib.intrinsics and np.allclose(back.distortion, calib.distortion)
    (tmp_path / "bad.json").write_text('{"T_base_camera": [[1, 0], [0, 1]]}')
    with pytest.raises(ValueError, match="rigid"):
        CameraCalibration.load(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="csar-calibrate"):
        CameraCalibration.load(tmp_path / "missing.json")


def test_cli_synthetic_and_board_image(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert main(["synthetic", "--views", "8", "--output", str(out)]) == 0
    assert "error" in capsys.readouterr().out
    assert CameraCalibration.load(out).method == "hand-eye"
    png = tmp_path / "board.png"
    assert main(["board-image", "--output", str(png), "--px-per-mm", "4"]) == 0
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    spec = BoardSpec()
    det = cv2.aruco.ArucoDetector(spec.aruco_dictionary(), cv2.aruco.DetectorParameters())
    _, ids, _ = det.detectMarkers(img)
    assert ids is not None and sorted(ids.ravel().tolist()) == list(range(20))
    assert main(["show", str(out)]) == 0


def _with(T=None, **changes):
    calib, _ = synthetic_hand_eye_check(seed=2, n_views=6)
    d = calib.to_dict()
    if T is not None:
        d["T_base_camera"] = T
    d["intrinsics"].update(changes)
    return d


def _T(where):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
    T[:3, 3] = (0.45, 0.0, 0.7)
    for (i, j), v in where.items():
        T[i, j] = v
    return T.tolist()


@pytest.mark.parametrize("content, problem", [
    (_with(_T({(0, 3): float("nan")})), "NaN or infinite"),
    (_with(_T({(1, 3): 1e308})), "more than 10 m"),
    (_with(_T({(3, 0): 1.0, (3, 1): 1.0, (3, 2): 1.0})), "bottom row"),
    (_with(np.diag([1.0, 1.0, -1.0, 1.0]).tolist()), "determinant"),  # a mirror
    (_with(fx=float("nan")), "intrinsics"),
    (_with(fx=1e308), "intrinsics"),
    (_with(width=-640), "size must be positive|intrinsics"),
    (_with(distortion=[float("inf")] * 5), "distortion"),
    (_with(T="eye"), "not numbers|rigid"),
    ("[" * 100000, "not a valid camera calibration"),
    ('{"T_base_camera": ' + "1" * 5000 + "}", "not a valid camera calibration"),
    ("[1, 2]", "malformed"),
])
def test_non_finite_or_malformed_calibration_files_are_refused_by_name(tmp_path, content,
                                                                     problem):
    import json

    path = tmp_path / "calib.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(ValueError, match=problem):
        CameraCalibration.load(path)


def test_a_calibration_built_in_code_is_checked_too():
    T = np.eye(4)
    T[3] = 1.0
    with pytest.raises(ValueError, match="bottom row"):
        CameraCalibration(T)
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        CameraCalibration(T)

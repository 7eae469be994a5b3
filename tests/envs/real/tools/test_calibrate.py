"""Calibration recovers known extrinsics from rendered ArUco views; the csar-calibrate CLI."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from csar_torchrl.envs.camera import CameraIntrinsics
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.se3 import invert_transform, pose_to_matrix
from csar_torchrl.envs.real.tools.calibrate import (
    BoardSpec,
    calibrate_from_board,
    render_board_view,
    synthetic_hand_eye_check,
    transform_error,
)
from csar_torchrl.envs.real.tools.calibrate_cli import main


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

"""The calibration file: a round trip, and non-finite or malformed files (or calibrations built
in code) refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.tools.calibrate import synthetic_hand_eye_check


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

"""Undistortion + projection of an exactly rendered, distorted synthetic scene."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from csar_torchrl.envs.camera import CameraIntrinsics, CameraPose
from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.cell.real_heightmap import RealHeightmapProjector
from csar_torchrl.envs.real.drivers.cameras import ReplayCamera, StaticCamera, record_frames
from csar_torchrl.envs.real.drivers.lens import distort_image, undistort_image
from csar_torchrl.envs.real.drivers.synthetic import SceneBox, render_table_scene
from csar_torchrl.envs.real.interfaces import CameraError, RGBDFrame

DIST = np.array([0.18, -0.12, 0.0012, -0.0015, 0.02])  # k1, k2, p1, p2, k3
BOXES = (
    SceneBox(0.40, -0.12, color=(220, 30, 30)),
    SceneBox(0.58, 0.13, color=(30, 200, 30)),
    SceneBox(0.66, -0.16, color=(30, 30, 220)),
)


@pytest.fixture(scope="module")
def scene():
    k = CameraIntrinsics.from_fov(1280, 720, fov_y_deg=50.0)
    pose = CameraPose.look_at((0.36, 0.0, 0.72), (0.5, 0.0, 0.0), up=(1.0, 0.0, 0.0))
    color, depth = render_table_scene(k, DIST, pose.matrix, BOXES)
    ws = Workspace.centered((0.5, 0.0), size=0.448, resolution=0.002)
    return k, pose.matrix, color, depth, ws


def _box_errors(maps, ws):
    errs, heights = [], []
    for b in BOXES:
        i0, j0 = ws.world_to_pixel(b.x, b.y)
        sl = (slice(max(i0 - 30, 0), i0 + 30), slice(max(j0 - 30, 0), j0 + 30))
        d = maps.depth[0][sl]
        ii, jj = np.nonzero(d > b.height / 2)
        assert ii.size > 0
        pts = ws.pixel_to_world(ii + sl[0].start, jj + sl[1].start)
        errs.append(float(np.hypot(pts[:, 0].mean() - b.x, pts[:, 1].mean() - b.y)))
        heights.append(float(np.median(d[ii, jj])))
    return np.array(errs), np.array(heights)


def test_undistortion_and_projection_within_2mm(scene):
    k, T, color, depth, ws = scene
    frame = RGBDFrame(color, depth, k, DIST)
    # fill=False: judge the projection itself; hole filling extends tops into their shadow
    maps = RealHeightmapProjector(T, ws, fill=False)(frame)
    assert maps.color.shape == (3, 224, 224) and maps.depth.shape == (1, 224, 224)
    errs, heights = _box_errors(maps, ws)
    assert errs.max() < 0.002, errs
    assert np.abs(heights - 0.065).max() < 0.002, heights
    # colours landed on the right cubes
    for b in BOXES:
        i, j = ws.world_to_pixel(b.x, b.y)
        assert tuple(maps.color[:, i, j]) == b.color
    # the test is sensitive: skipping undistortion misplaces the cubes by much more
    errs_raw, _ = _box_errors(RealHeightmapProjector(T, ws, undistort=False, fill=False)(frame), ws)
    assert errs_raw.max() > 0.003 and errs_raw.max() > 2 * errs.max(), (errs, errs_raw)


def test_invalid_depth_never_becomes_nan(scene):
    k, T, color, depth, ws = scene
    rng = np.random.default_rng(0)
    depth = depth.copy()
    depth[rng.random(depth.shape) < 0.3] = 0.0  # Kinect: 0 = invalid
    depth[:40] = np.nan  # a broken driver
    for fill in (True, False):
        maps = RealHeightmapProjector(T, ws, fill=fill)(RGBDFrame(color, depth, k, DIST))
        assert np.isfinite(maps.depth).all() and maps.depth.min() >= 0.0
        if not fill:
            errs, _ = _box_errors(maps, ws)
            assert errs.max() < 0.002, errs


def test_distort_then_undistort_roundtrip():
    k = CameraIntrinsics.from_fov(320, 240, fov_y_deg=50.0)
    rng = np.random.default_rng(1)
    img = np.kron(rng.integers(0, 255, (24, 32)), np.ones((10, 10))).astype(np.float32)
    distorted = distort_image(img, k.matrix, DIST, depth=True)
    back = undistort_image(distorted, k.matrix, DIST, depth=True)
    centre = (slice(40, 200), slice(50, 270))
    err_back = np.mean(np.abs(back[centre] - img[centre]))
    err_distorted = np.mean(np.abs(distorted[centre] - img[centre]))
    assert err_back < 0.3 * err_distorted, (err_back, err_distorted)


def test_replay_camera_roundtrip(tmp_path):
    cam = StaticCamera()
    record_frames(cam, tmp_path, n=3)
    replay = ReplayCamera(tmp_path, loop=False)
    frames = [replay.capture() for _ in range(3)]
    assert np.array_equal(frames[0].color, cam.capture().color)
    assert np.allclose(frames[2].depth, cam.capture().depth)
    assert np.allclose(replay.distortion, cam.distortion)
    with pytest.raises(CameraError, match="replayed"):
        replay.capture()
    with pytest.raises(FileNotFoundError, match="record_frames"):
        ReplayCamera(tmp_path / "missing")


def test_missing_hardware_package_names_the_extra(monkeypatch):
    from csar_torchrl.envs.real.drivers.cameras import AzureKinectCamera, RealSenseCamera
    from csar_torchrl.envs.real.drivers.ur_arm import URRTDEArm

    # ur-rtde is in the dev extra (its driver tests use it): hide the packages, as on a machine
    # without them (a None entry in sys.modules makes the import raise ImportError)
    for module in ("pyk4a", "pyrealsense2", "rtde_control", "rtde_receive", "dashboard_client"):
        monkeypatch.setitem(sys.modules, module, None)
    for build, extra in ((AzureKinectCamera, "kinect"), (RealSenseCamera, "realsense"),
                         (lambda: URRTDEArm("10.0.0.1"), "ur")):
        try:
            build()
        except ImportError as err:
            assert f"csar_torchrl[{extra}]" in str(err)
        else:  # pragma: no cover - only where the package and a device exist
            pytest.fail("expected an ImportError without the hardware package")

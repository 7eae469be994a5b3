"""Camera drivers at their boundary: fake ``pyrealsense2`` / ``pyk4a`` modules that follow the
vendors' documented Python APIs, and librealsense's lens formulas (``rsutil.h``) as the oracle."""

from __future__ import annotations

import enum
import sys
import types
from dataclasses import dataclass

import numpy as np
import pytest

from csar_torchrl.envs.real.drivers.cameras import (
    AzureKinectCamera,
    RealSenseCamera,
    realsense_distort_normalized,
)
from csar_torchrl.envs.real.drivers.lens import undistort_image
from csar_torchrl.envs.real.interfaces import CameraError

W, H, F, CX, CY = 320, 180, 160.0, 160.0, 90.0
K = np.array([[F, 0, CX], [0, F, CY], [0, 0, 1.0]])
#: a strong inverse Brown-Conrady lens (librealsense model) and a D455-like one
STRONG = (-0.30, 0.10, 0.010, -0.010, 0.0)
BLOBS = [(22.0, 16.0), (298.0, 163.0), (160.0, 90.0), (40.0, 158.0), (290.0, 24.0)]


def sdk_deproject(x, y, c):
    """``rs2_deproject_pixel_to_point`` for RS2_DISTORTION_INVERSE_BROWN_CONRADY (rsutil.h):
    ten fixed-point iterations on normalized coordinates."""
    x0, y0 = x, y
    for _ in range(10):
        r2 = x * x + y * y
        icdist = 1.0 / (1 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2)
        xq, yq = x / icdist, y / icdist
        dx = 2 * c[2] * xq * yq + c[3] * (r2 + 2 * xq * xq)
        dy = 2 * c[3] * xq * yq + c[2] * (r2 + 2 * yq * yq)
        x, y = (x0 - dx) * icdist, (y0 - dy) * icdist
    return x, y


def render_through_lens(coeffs) -> np.ndarray:
    """What the RealSense colour sensor captures of Gaussian dots at ``BLOBS`` (ideal pixels)."""
    v, u = np.indices((H, W), dtype=np.float64)
    xu, yu = sdk_deproject((u - CX) / F, (v - CY) / F, np.asarray(coeffs))
    pu, pv = xu * F + CX, yu * F + CY
    img = np.zeros((H, W))
    for bx, by in BLOBS:
        img += np.exp(-((pu - bx) ** 2 + (pv - by) ** 2) / (2 * 1.5**2))
    return np.repeat((255 * np.clip(img, 0, 1)).astype(np.uint8)[..., None], 3, axis=2)


def blob_centre(img: np.ndarray, bx: float, by: float) -> tuple[float, float]:
    g = img[..., 0].astype(np.float64)
    x0, y0 = int(round(bx)), int(round(by))
    win = g[max(0, y0 - 7):y0 + 8, max(0, x0 - 7):x0 + 8]
    vv, uu = np.indices(win.shape)
    wsum = win.sum()
    return (uu * win).sum() / wsum + max(0, x0 - 7), (vv * win).sum() / wsum + max(0, y0 - 7)


# ---------------------------------------------------------------------------- fake pyrealsense2
def make_pyrealsense2(*, model="inverse_brown_conrady", coeffs=STRONG, devices=1):
    """A ``pyrealsense2`` following its documented Python API (pipeline, config, align, stream,
    format, distortion, intrinsics, frames with ``get_data()``)."""
    rs = types.ModuleType("pyrealsense2")
    rs.distortion = enum.Enum("distortion", ["none", "modified_brown_conrady",
                                             "inverse_brown_conrady", "ftheta", "brown_conrady",
                                             "kannala_brandt4"])
    rs.stream = enum.Enum("stream", ["color", "depth"])
    rs.format = enum.Enum("format", ["rgb8", "z16"])
    color = render_through_lens(coeffs)
    depth = np.full((H, W), 500, np.uint16)
    lens_model, lens_coeffs = getattr(rs.distortion, model), tuple(coeffs)

    @dataclass
    class intrinsics:  # noqa: N801 - pyrealsense2 name
        width: int = W
        height: int = H
        fx: float = F
        fy: float = F
        ppx: float = CX
        ppy: float = CY
        model: object = lens_model
        coeffs: tuple = lens_coeffs

    class _Frame:
        def __init__(self, data):
            self.data = data

        def get_data(self):
            return self.data

        def __bool__(self):
            return True

    class _FrameSet:
        def get_color_frame(self):
            return _Frame(color)

        def get_depth_frame(self):
            return _Frame(depth)

    class config:  # noqa: N801
        def __init__(self):
            self.streams = []

        def enable_device(self, serial):
            self.serial = serial

        def enable_stream(self, stream, w, h, fmt, fps):
            self.streams.append((stream, w, h, fmt, fps))

    class _Profile:
        def get_device(self):
            return types.SimpleNamespace(first_depth_sensor=lambda: types.SimpleNamespace(
                get_depth_scale=lambda: 0.001))

        def get_stream(self, stream):
            return types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(
                get_intrinsics=intrinsics))

    class pipeline:  # noqa: N801
        def start(self, cfg):
            if devices == 0:
                raise RuntimeError("No device connected")
            if any((w, h, fps) != (W, H, 30) for _, w, h, _, fps in cfg.streams):
                raise RuntimeError("Couldn't resolve requests")
            self.stopped = False
            return _Profile()

        def wait_for_frames(self, timeout_ms=5000):
            return _FrameSet()

        def stop(self):
            self.stopped = True

    class align:  # noqa: N801
        def __init__(self, to):
            self.to = to

        def process(self, frames):
            return frames

    rs.intrinsics, rs.config, rs.pipeline, rs.align = intrinsics, config, pipeline, align
    return rs


def test_sdk_projection_formula_inverts_the_sdk_deprojection():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.9, 0.9, 200), rng.uniform(-0.5, 0.5, 200)
    c = (-0.055, 0.065, -0.0005, 0.0007, -0.02)  # D455-like colour coefficients
    xd, yd = realsense_distort_normalized(x, y, c)
    xu, yu = sdk_deproject(xd, yd, np.asarray(c))
    assert np.max(np.abs(np.r_[xu - x, yu - y])) * F < 1e-6


def test_inverse_brown_conrady_is_removed_with_librealsenses_model(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", make_pyrealsense2())
    cam = RealSenseCamera(width=W, height=H, fps=30)
    frame = cam.capture()
    # downstream undistorts with the reported (OpenCV) distortion, as the heightmap projector does
    img = undistort_image(frame.color, frame.intrinsics.matrix, frame.distortion)
    errors = [np.hypot(*np.subtract(blob_centre(img, bx, by), (bx, by))) for bx, by in BLOBS]
    assert max(errors) < 0.3, errors
    assert not np.any(frame.distortion)
    assert frame.depth.shape == (H, W) and np.isclose(frame.depth[H // 2, W // 2], 0.5)
    cam.close()


def test_brown_conrady_coefficients_pass_through_as_opencv(monkeypatch):
    c = (-0.05, 0.02, 0.001, 0.0, 0.0)
    monkeypatch.setitem(sys.modules, "pyrealsense2", make_pyrealsense2(model="brown_conrady",
                                                                       coeffs=c))
    cam = RealSenseCamera(width=W, height=H, fps=30)
    assert np.allclose(cam.distortion, c)


def test_fisheye_models_are_refused_and_the_pipeline_stopped(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", make_pyrealsense2(model="kannala_brandt4",
                                                                       coeffs=(0.1, 0, 0, 0, 0)))
    with pytest.raises(CameraError, match="kannala_brandt4.*does not handle"):
        RealSenseCamera(width=W, height=H, fps=30)


@pytest.mark.parametrize("devices,kw,match", [(0, {}, "No device connected.*USB 3"),
                                              (1, {"fps": 90}, "resolve requests.*this mode")])
def test_realsense_start_errors_are_wrapped(monkeypatch, devices, kw, match):
    monkeypatch.setitem(sys.modules, "pyrealsense2", make_pyrealsense2(devices=devices))
    with pytest.raises(CameraError, match=match):
        RealSenseCamera(width=W, height=H, **kw)


def test_missing_libusb_is_named(monkeypatch):
    import importlib

    real_import = importlib.import_module

    def fake_import(name, *a, **k):
        if name == "pyrealsense2":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file")
        return real_import(name, *a, **k)

    monkeypatch.delitem(sys.modules, "pyrealsense2", raising=False)
    monkeypatch.setattr(importlib, "import_module", fake_import)
    with pytest.raises(ImportError, match="installed but cannot load.*apt-get install libusb"):
        RealSenseCamera()


# ---------------------------------------------------------------------------- fake pyk4a
class K4AException(Exception):
    pass


def make_pyk4a(*, start_error: str | None = None):
    """A ``pyk4a`` following its documented API (``Config``, ``PyK4A.start``, ``calibration``,
    ``get_capture``); the device refuses modes the Azure Kinect DK does not have."""
    k4a = types.ModuleType("pyk4a")
    k4a.ColorResolution = enum.Enum("ColorResolution", ["RES_720P", "RES_1080P", "RES_1440P",
                                                        "RES_1536P", "RES_2160P", "RES_3072P"])
    k4a.DepthMode = enum.Enum("DepthMode", ["NFOV_2X2BINNED", "NFOV_UNBINNED", "WFOV_2X2BINNED",
                                            "WFOV_UNBINNED", "PASSIVE_IR"])
    k4a.FPS = enum.Enum("FPS", ["FPS_5", "FPS_15", "FPS_30"])
    k4a.ImageFormat = enum.Enum("ImageFormat", ["COLOR_MJPG", "COLOR_BGRA32"])
    k4a.CalibrationType = enum.Enum("CalibrationType", ["DEPTH", "COLOR"])
    k4a.K4AException = K4AException

    @dataclass
    class Config:
        color_resolution: object = k4a.ColorResolution.RES_720P
        color_format: object = k4a.ImageFormat.COLOR_MJPG
        depth_mode: object = k4a.DepthMode.NFOV_UNBINNED
        camera_fps: object = k4a.FPS.FPS_30
        synchronized_images_only: bool = False

    class PyK4A:
        def __init__(self, config=None, device_id=0):
            self.config, self.device_id = config, device_id

        def start(self):
            if start_error:
                raise K4AException(start_error)
            slow = (self.config.depth_mode == k4a.DepthMode.WFOV_UNBINNED
                    or self.config.color_resolution == k4a.ColorResolution.RES_3072P)
            if slow and self.config.camera_fps == k4a.FPS.FPS_30:
                raise K4AException("k4a_device_start_cameras failed")
            self.calibration = types.SimpleNamespace(
                get_camera_matrix=lambda t: np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]),
                get_distortion_coefficients=lambda t: np.zeros(8))

        def get_capture(self, timeout=-1):
            bgra = np.zeros((48, 64, 4), np.uint8)
            bgra[..., 2] = 200  # red in BGRA
            return types.SimpleNamespace(color=bgra,
                                         transformed_depth=np.full((48, 64), 700, np.uint16))

        def stop(self):
            pass

    k4a.Config, k4a.PyK4A = Config, PyK4A
    return k4a


def test_kinect_wfov_unbinned_needs_15_fps(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyk4a", make_pyk4a())
    with pytest.raises(ValueError, match="WFOV_UNBINNED.*15 fps at most.*fps=15"):
        AzureKinectCamera(depth_mode="WFOV_UNBINNED")
    with pytest.raises(ValueError, match="3072p.*15 fps at most"):
        AzureKinectCamera(color_resolution="3072p")
    cam = AzureKinectCamera(depth_mode="WFOV_UNBINNED", fps=15)
    assert cam.device.config.camera_fps.name == "FPS_15"
    frame = cam.capture()
    assert frame.color[0, 0].tolist() == [200, 0, 0] and np.isclose(frame.depth[0, 0], 0.7)
    assert cam.intrinsics.width == 64 and len(cam.distortion) == 8


def test_kinect_start_errors_are_wrapped(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyk4a", make_pyk4a(start_error="Cannot open device"))
    with pytest.raises(CameraError, match="did not start.*Cannot open device.*USB 3"):
        AzureKinectCamera()


def test_kinect_bad_mode_names_are_clear(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyk4a", make_pyk4a())
    with pytest.raises(ValueError, match="depth_mode 'WFOV' unknown"):
        AzureKinectCamera(depth_mode="WFOV")
    with pytest.raises(ValueError, match="fps must be one of"):
        AzureKinectCamera(fps=60)

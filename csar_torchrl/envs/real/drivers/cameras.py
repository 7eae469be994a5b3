"""RGB-D camera drivers: Azure Kinect (``pyk4a``), RealSense (``pyrealsense2``), replay from disk.

All return :class:`~csar_torchrl.envs.real.interfaces.RGBDFrame`: RGB uint8 colour, float32
depth in metres **registered to the colour image**, 0 = invalid (no return, saturation, out of
range), plus the colour camera's intrinsics and OpenCV distortion coefficients.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from csar_torchrl.envs.camera import CameraIntrinsics
from csar_torchrl.envs.real.drivers._optional import require
from csar_torchrl.envs.real.drivers.lens import undistort_with_model
from csar_torchrl.envs.real.interfaces import (
    CameraError,
    RGBDCamera,
    RGBDFrame,
    intrinsics_from_dict,
    intrinsics_to_dict,
)
from csar_torchrl.json_files import read_json


class _CalibratedCamera(RGBDCamera):
    """A camera whose intrinsics and distortion are read once (``_intrinsics``,
    ``_distortion``)."""

    _intrinsics: CameraIntrinsics
    _distortion: np.ndarray

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def distortion(self) -> np.ndarray:
        return self._distortion


class AzureKinectCamera(_CalibratedCamera):
    """Azure Kinect DK through ``pyk4a`` (``pip install csar_torchrl[kinect]``; pyk4a builds
    only against Microsoft's Azure Kinect Sensor SDK, which must be installed first).

    Depth is ``capture.transformed_depth`` (the depth camera re-projected into the colour camera
    by the Azure Kinect SDK), in millimetres, 0 = invalid. Distortion is the colour camera's
    factory calibration (OpenCV rational model, 8 coefficients).

    The SDK's mode limits (Azure Kinect DK hardware specification) are checked before the device
    is opened: ``WFOV_UNBINNED`` depth and ``3072p`` colour run at most 15 fps.

    Keyword Args:
        color_resolution: ``"720p"``, ``"1080p"``, ``"1440p"``, ``"1536p"``, ``"2160p"``,
            ``"3072p"``.
        depth_mode: ``"NFOV_UNBINNED"``, ``"NFOV_2X2BINNED"``, ``"WFOV_2X2BINNED"``,
            ``"WFOV_UNBINNED"``.
        fps: 5, 15 or 30.
        device_id: which Kinect.
        timeout: seconds to wait for a capture.
    """

    _RES = {"720p": "RES_720P", "1080p": "RES_1080P", "1440p": "RES_1440P",
            "1536p": "RES_1536P", "2160p": "RES_2160P", "3072p": "RES_3072P"}
    _DEPTH = ("NFOV_UNBINNED", "NFOV_2X2BINNED", "WFOV_2X2BINNED", "WFOV_UNBINNED")
    _FPS = {5: "FPS_5", 15: "FPS_15", 30: "FPS_30"}

    def __init__(
        self,
        *,
        color_resolution: str = "720p",
        depth_mode: str = "NFOV_UNBINNED",
        fps: int = 30,
        device_id: int = 0,
        timeout: float = 2.0,
    ):
        if color_resolution not in self._RES:
            raise ValueError(
                f"color_resolution {color_resolution!r} unknown; use one of {list(self._RES)}."
            )
        if depth_mode not in self._DEPTH:
            raise ValueError(f"depth_mode {depth_mode!r} unknown; use one of {list(self._DEPTH)}.")
        if fps not in self._FPS:
            raise ValueError(f"fps must be one of {list(self._FPS)}, got {fps!r}.")
        for slow, what in ((depth_mode == "WFOV_UNBINNED", "depth_mode='WFOV_UNBINNED'"),
                           (color_resolution == "3072p", "color_resolution='3072p'")):
            if slow and fps > 15:
                raise ValueError(
                    f"the Azure Kinect runs {what} at 15 fps at most, got fps={fps}; pass fps=15 "
                    "(or use depth_mode='WFOV_2X2BINNED' / 'NFOV_UNBINNED' for 30 fps)."
                )
        k4a = require("pyk4a")
        config = k4a.Config(
            color_resolution=getattr(k4a.ColorResolution, self._RES[color_resolution]),
            depth_mode=getattr(k4a.DepthMode, depth_mode),
            camera_fps=getattr(k4a.FPS, self._FPS[fps]),
            color_format=k4a.ImageFormat.COLOR_BGRA32,
            synchronized_images_only=True,
        )
        self._k4a = k4a
        self.timeout = float(timeout)
        self.device = k4a.PyK4A(config, device_id=device_id)
        try:
            self.device.start()
        except Exception as err:  # noqa: BLE001 - pyk4a raises K4AException and friends
            raise CameraError(
                f"Azure Kinect {device_id} did not start ({type(err).__name__}: {err}) with "
                f"{color_resolution} colour, {depth_mode} depth at {fps} fps; check the USB 3 "
                "cable and power supply, that no other program (k4aviewer) holds the device, "
                "and that the Azure Kinect SDK's udev rules are installed."
            ) from err
        try:
            calib = self.device.calibration
            K = np.asarray(calib.get_camera_matrix(k4a.CalibrationType.COLOR),
                           dtype=np.float64)
            dist = np.asarray(calib.get_distortion_coefficients(k4a.CalibrationType.COLOR),
                              dtype=np.float64)
            first = self._grab()
        except Exception:
            self.device.stop()
            raise
        h, w = first.color.shape[:2]
        self._intrinsics = CameraIntrinsics(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        self._distortion = dist
        self._first = first

    def _grab(self):
        try:
            cap = self.device.get_capture(timeout=int(self.timeout * 1000))
        except Exception as err:  # noqa: BLE001 - pyk4a raises K4ATimeoutException etc.
            raise CameraError(f"Azure Kinect capture failed: {err}") from err
        if cap.color is None or cap.transformed_depth is None:
            raise CameraError("Azure Kinect capture has no colour or no transformed depth.")
        return cap

    def capture(self) -> RGBDFrame:
        """One aligned frame (BGRA -> RGB, mm -> m)."""
        cap = self._first if self._first is not None else self._grab()
        self._first = None
        color = np.ascontiguousarray(cap.color[..., 2::-1])
        depth = cap.transformed_depth.astype(np.float32) / 1000.0
        return RGBDFrame(color, depth, self._intrinsics, self._distortion, time.time())

    def close(self) -> None:
        self.device.stop()


def realsense_distort_normalized(x, y, coeffs):
    """librealsense's ``rs2_project_point_to_pixel`` for ``modified_brown_conrady`` and
    ``inverse_brown_conrady`` (``rsutil.h``), on normalized coordinates: the radial factor is
    applied first and the tangential terms are evaluated at the radially distorted point (in
    OpenCV's Brown-Conrady they are evaluated at the ideal point).

    Examples:
        >>> [float(v) for v in realsense_distort_normalized(0.5, 0.0, (0.1, 0, 0, 0, 0))]
        [0.5125, 0.0]
    """
    c = np.asarray(coeffs, dtype=np.float64)
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    x, y = x * f, y * f
    return (x + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x),
            y + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y))


class RealSenseCamera(_CalibratedCamera):
    """Intel RealSense (D4xx) through ``pyrealsense2`` (``pip install csar_torchrl[realsense]``;
    pyrealsense2 imports only with the system ``libusb-1.0``).

    Depth is aligned to colour with ``rs.align(rs.stream.color)`` and scaled by the device's
    depth scale; 0 = invalid.

    Lens model: the D455 colour stream (and others) reports ``rs.distortion.inverse_brown_conrady``
    (or ``modified_brown_conrady``). Those coefficients are **not** OpenCV coefficients:
    librealsense projects with the radial factor first and the tangential terms at the radially
    distorted point (:func:`realsense_distort_normalized`, from ``rsutil.h``). With
    ``undistort=True`` (default) the driver removes that lens exactly (a remap built from the
    SDK's own formula) and reports a pinhole image (:attr:`distortion` all zero);
    ``brown_conrady`` coefficients are OpenCV's formula and are passed on as they are;
    ``ftheta`` and ``kannala_brandt4`` (fisheye) streams are refused.

    Keyword Args:
        width, height, fps: stream settings for both colour and depth.
        serial: a device serial number (None: the first device).
        timeout: seconds to wait for frames.
        undistort: remove librealsense-model lens distortion in the driver.
    """

    def __init__(
        self,
        *,
        width: int = 1280,
        height: int = 720,
        fps: int = 30,
        serial: str | None = None,
        timeout: float = 2.0,
        undistort: bool = True,
    ):
        rs = require("pyrealsense2")
        self._rs = rs
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        if serial is not None:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as err:
            raise CameraError(
                f"RealSense {serial or '(first device)'} did not start {width}x{height} colour + "
                f"depth at {fps} fps ({err}); check that it is on a USB 3 port (`rs-enumerate-"
                "devices`), that no other program holds it, and that this mode exists for the "
                "model (D455 colour: 1280x720 at 30 fps)."
            ) from err
        try:
            self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            self.align = rs.align(rs.stream.color)
            intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            self._intrinsics = CameraIntrinsics(intr.width, intr.height, intr.fx, intr.fy,
                                                intr.ppx, intr.ppy)
            self._coeffs, self._distortion = self._lens(rs, intr, undistort)
        except Exception:
            self.pipeline.stop()
            raise
        self.model = str(intr.model)
        self.timeout = float(timeout)

    @staticmethod
    def _lens(rs, intr, undistort: bool):
        """``(coefficients removed in the driver or None, OpenCV distortion to report)``."""
        coeffs = np.asarray(intr.coeffs, dtype=np.float64)[:5]
        model = intr.model
        if model == rs.distortion.none or not np.any(coeffs):
            return None, np.zeros(5)
        if model == rs.distortion.brown_conrady:
            return None, coeffs
        if model in (rs.distortion.inverse_brown_conrady, rs.distortion.modified_brown_conrady):
            if not undistort:
                raise ValueError(
                    f"the RealSense colour stream uses {model} distortion, which OpenCV cannot "
                    "represent; keep undistort=True so the driver removes it."
                )
            return coeffs, np.zeros(5)
        raise CameraError(
            f"the RealSense colour stream uses {model} distortion (a fisheye model) that this "
            "driver does not handle; use a colour stream with a Brown-Conrady model."
        )

    def capture(self) -> RGBDFrame:
        """One aligned frame (undistorted in the driver when the lens model needs it)."""
        try:
            frames = self.pipeline.wait_for_frames(int(self.timeout * 1000))
        except RuntimeError as err:
            raise CameraError(f"RealSense wait_for_frames failed: {err}") from err
        frames = self.align.process(frames)
        c, d = frames.get_color_frame(), frames.get_depth_frame()
        if not c or not d:
            raise CameraError("RealSense frame set has no colour or no depth frame.")
        color = np.asanyarray(c.get_data()).copy()
        depth = np.asanyarray(d.get_data()).astype(np.float32) * self.depth_scale
        if self._coeffs is not None:
            K = self._intrinsics.matrix
            color = undistort_with_model(color, K, self._coeffs, realsense_distort_normalized)
            depth = undistort_with_model(depth, K, self._coeffs, realsense_distort_normalized,
                                         depth=True)
        return RGBDFrame(color, depth, self._intrinsics, self._distortion, time.time())

    def close(self) -> None:
        self.pipeline.stop()


# ---------------------------------------------------------------------------- static
class StaticCamera(_CalibratedCamera):
    """A fixed, exactly known synthetic scene (table + boxes) seen through a distorted lens.

    For dry runs, docs and tests: it always returns the same frame, rendered by
    :func:`~csar_torchrl.envs.real.drivers.synthetic.render_table_scene`. :attr:`T_base_camera` and
    :attr:`workspace` are the ground truth a projector needs.

    Keyword Args:
        width, height: image size (default 320x180).
        distortion: OpenCV ``(k1, k2, p1, p2, k3)``.
        boxes: :class:`~csar_torchrl.envs.real.drivers.synthetic.SceneBox` es (default: one cube).
        center, camera_height, fov_y_deg: a top-down camera above ``center``.
        heightmap_size, heightmap_resolution: the :attr:`workspace` grid.
    """

    def __init__(
        self,
        *,
        width: int = 320,
        height: int = 180,
        distortion=(0.08, -0.05, 0.001, -0.001, 0.01),
        boxes=None,
        center=(0.5, 0.0),
        camera_height: float = 0.7,
        fov_y_deg: float = 45.0,
        heightmap_size: int = 64,
        heightmap_resolution: float = 0.007,
    ):
        from csar_torchrl.envs.camera import PinholeCamera
        from csar_torchrl.envs.heightmap import Workspace
        from csar_torchrl.envs.real.drivers.synthetic import SceneBox, render_table_scene

        cam = PinholeCamera.top_down(center=center, height=camera_height, width_px=width,
                                     height_px=height, fov_y_deg=fov_y_deg)
        self._intrinsics = cam.intrinsics
        self._distortion = np.asarray(distortion, dtype=np.float64)
        self.T_base_camera = cam.pose.matrix
        self.workspace = Workspace.from_heightmap_size(
            center, heightmap_size=heightmap_size, resolution=heightmap_resolution
        )
        self.boxes = tuple(boxes) if boxes is not None else (SceneBox(center[0], center[1]),)
        self._color, self._depth = render_table_scene(
            self._intrinsics, self._distortion, self.T_base_camera, self.boxes
        )

    def capture(self) -> RGBDFrame:
        return RGBDFrame(self._color.copy(), self._depth.copy(), self._intrinsics,
                         self._distortion, time.time())


# ---------------------------------------------------------------------------- replay
_META = "camera.json"


def record_frames(camera: RGBDCamera, directory, n: int = 1) -> list[Path]:
    """Capture ``n`` frames from ``camera`` into ``directory`` (``frame_000000.npz`` ... and
    ``camera.json`` with intrinsics and distortion) for :class:`ReplayCamera`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / _META).write_text(
        json.dumps(intrinsics_to_dict(camera.intrinsics, camera.distortion), indent=2)
    )
    existing = len(sorted(directory.glob("frame_*.npz")))
    paths = []
    for k in range(n):
        f = camera.capture()
        p = directory / f"frame_{existing + k:06d}.npz"
        np.savez_compressed(p, color=f.color, depth=f.depth.astype(np.float32),
                            timestamp=np.float64(f.timestamp))
        paths.append(p)
    return paths


class ReplayCamera(_CalibratedCamera):
    """Replays frames written by :func:`record_frames` (or any ``frame_*.npz`` with ``color``
    uint8 ``[H, W, 3]`` and ``depth`` metres ``[H, W]``, plus ``camera.json``).

    Args:
        directory: the recording folder.

    Keyword Args:
        loop: start over after the last frame (else raise :class:`CameraError`).

    Examples:
        >>> import tempfile
        >>> from csar_torchrl.envs.real.drivers.cameras import ReplayCamera, record_frames
        >>> d = tempfile.mkdtemp()
        >>> _ = record_frames(StaticCamera(), d, n=2)
        >>> cam = ReplayCamera(d)
        >>> cam.capture().depth.dtype
        dtype('float32')
    """

    def __init__(self, directory, *, loop: bool = True):
        self.directory = Path(directory)
        meta = self.directory / _META
        if not meta.exists():
            raise FileNotFoundError(
                f"ReplayCamera: {meta} not found; record with "
                "csar_torchrl.envs.real.drivers.cameras.record_frames(camera, directory, n)."
            )
        try:
            self._intrinsics, self._distortion = intrinsics_from_dict(
                read_json(meta, max_bytes=1 << 20, what="recorded camera's intrinsics"))
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"ReplayCamera: {meta} holds no intrinsics ({err!r}); record "
                             "again with record_frames().") from err
        self.files = sorted(self.directory.glob("frame_*.npz"))
        if not self.files:
            raise FileNotFoundError(f"ReplayCamera: no frame_*.npz files in {self.directory}.")
        self.loop = bool(loop)
        self._next = 0

    def capture(self) -> RGBDFrame:
        """The next recorded frame."""
        if self._next >= len(self.files):
            if not self.loop:
                raise CameraError(f"ReplayCamera: all {len(self.files)} frames replayed.")
            self._next = 0
        with np.load(self.files[self._next]) as z:
            color = z["color"].astype(np.uint8)
            depth = np.nan_to_num(z["depth"].astype(np.float32), nan=0.0, posinf=0.0,
                                  neginf=0.0)
            ts = float(z["timestamp"]) if "timestamp" in z else 0.0
        self._next += 1
        k = self._intrinsics
        if color.shape[:2] != (k.height, k.width) or depth.shape != (k.height, k.width):
            raise CameraError(
                f"ReplayCamera: frame {self.files[self._next - 1].name} is {color.shape[:2]} / "
                f"{depth.shape}, but camera.json says {k.height}x{k.width}."
            )
        return RGBDFrame(color, depth, self._intrinsics, self._distortion, ts)

"""The three hardware interfaces the real environment is written against.

* :class:`ArmDriver` — linear and joint moves, the current TCP pose, robot and safety status
  (including the protective stop) and protective-stop recovery.
* :class:`GripperDriver` — activate, grip, release, object detected.
* :class:`RGBDCamera` — aligned colour + depth frames with intrinsics and lens distortion.
* :class:`HardwareSource` — builds the drivers of a cell (the simulated cell does).

Every concrete driver (ur_rtde, Robotiq EPick, Azure Kinect, RealSense, replay, simulated
hardware) implements one of these; the environment never sees anything else. Arm commands from
the environment always go through :class:`~csar_torchrl.envs.real.safety.layer.SafetyLayer`,
which is itself an :class:`ArmDriver` wrapping the real one.

Conventions: poses are UR poses ``[x, y, z, rx, ry, rz]`` (metres, rotation vector) in the robot
base frame; joint vectors are 6 radians; speeds m/s (linear) or rad/s (joint); accelerations m/s^2
or rad/s^2; timeouts seconds.
"""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field

import numpy as np

from csar_torchrl.envs.camera import CameraIntrinsics


class HardwareError(RuntimeError):
    """A hardware driver could not do what it was asked (connection, timeout, fault)."""


class ArmMotionError(HardwareError):
    """A move was refused or did not finish (ur_rtde returned ``False``, timeout, not running)."""


class ProtectiveStopError(ArmMotionError):
    """The robot entered a protective stop during (or before) a move."""


class GripperError(HardwareError):
    """The gripper did not answer, answered nonsense, or reported a fault."""


class CameraError(HardwareError):
    """No frame could be read from the camera."""


class RobotFaultError(HardwareError):
    """The robot could not be brought back into a usable state; a person must intervene."""


class SafetyMode(enum.IntEnum):
    """UR safety modes as reported by RTDE ``safety_mode`` (``getSafetyMode``)."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11


@dataclass
class ArmStatus:
    """A snapshot of the arm's state."""

    tcp_pose: np.ndarray
    joint_positions: np.ndarray
    safety_mode: int = int(SafetyMode.NORMAL)
    robot_mode: int = 7  # UR robot mode 7 = RUNNING
    program_running: bool = True
    protective_stopped: bool = False
    emergency_stopped: bool = False

    @property
    def ok(self) -> bool:
        """True when the arm can take commands."""
        return (
            self.program_running
            and not self.protective_stopped
            and not self.emergency_stopped
            and self.safety_mode in (int(SafetyMode.NORMAL), int(SafetyMode.REDUCED))
        )


class ArmDriver(abc.ABC):
    """A 6-axis arm. Moves block until done and raise on failure (never return False)."""

    @abc.abstractmethod
    def move_linear(
        self, pose, *, speed: float, acceleration: float, timeout: float | None = None
    ) -> None:
        """Move the TCP in a straight line to ``pose``; raise :class:`ArmMotionError` on failure."""

    @abc.abstractmethod
    def move_joint(
        self, q, *, speed: float, acceleration: float, timeout: float | None = None
    ) -> None:
        """Move in joint space to ``q``; raise :class:`ArmMotionError` on failure."""

    @abc.abstractmethod
    def get_tcp_pose(self) -> np.ndarray:
        """Current TCP pose ``[x, y, z, rx, ry, rz]``."""

    @abc.abstractmethod
    def get_joint_positions(self) -> np.ndarray:
        """Current joint angles (6,)."""

    @abc.abstractmethod
    def get_status(self) -> ArmStatus:
        """Robot and safety status."""

    def get_tcp_offset(self) -> np.ndarray | None:
        """The active TCP in the flange frame ``[x, y, z, rx, ry, rz]`` (ur_rtde:
        ``getTCPOffset()``), or ``None`` when the driver cannot report it.

        :class:`~csar_torchrl.envs.real.safety.layer.SafetyLayer` checks joint moves at this TCP and
        refuses every move once it changes; a driver returning ``None`` gets joint moves only
        with ``SafetyLimits(tcp_offset=...)``.
        """
        return None

    def is_protective_stopped(self) -> bool:
        """True while the robot is in a protective stop."""
        return self.get_status().protective_stopped

    @abc.abstractmethod
    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        """Unlock a protective stop once the robot allows it; True when the arm is ready again."""

    def stop(self) -> None:  # noqa: B027 - optional hook
        """Decelerate and stop any motion (best effort)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release connections."""


class GripperDriver(abc.ABC):
    """A suction (or any binary) gripper."""

    @abc.abstractmethod
    def activate(self, *, timeout: float = 5.0) -> None:
        """Bring the gripper into its operational state."""

    @abc.abstractmethod
    def grip(self, *, timeout: float = 2.0) -> bool:
        """Switch suction on and wait until an object is held or ``timeout``; True if held."""

    @abc.abstractmethod
    def release(self, *, timeout: float = 2.0) -> None:
        """Switch suction off (and blow off where supported)."""

    @abc.abstractmethod
    def object_detected(self) -> bool:
        """True while an object is held."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release connections."""


def intrinsics_to_dict(k: CameraIntrinsics, distortion=None) -> dict:
    """JSON-friendly form of intrinsics (+ OpenCV distortion ``k1, k2, p1, p2, k3``)."""
    d = {"width": int(k.width), "height": int(k.height), "fx": float(k.fx), "fy": float(k.fy),
         "cx": float(k.cx), "cy": float(k.cy)}
    if distortion is not None:
        d["distortion"] = [float(v) for v in np.asarray(distortion).ravel()]
    return d


def intrinsics_from_dict(d: dict) -> tuple[CameraIntrinsics, np.ndarray]:
    """Inverse of :func:`intrinsics_to_dict`: ``(intrinsics, distortion (5,))``."""
    k = CameraIntrinsics(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                         float(d["cx"]), float(d["cy"]))
    return k, np.asarray(d.get("distortion", np.zeros(5)), dtype=np.float64)


@dataclass
class RGBDFrame:
    """One aligned RGB-D frame.

    ``color`` is uint8 ``[H, W, 3]`` RGB; ``depth`` is float32 ``[H, W]`` metres along the optical
    axis, registered to the colour image, with **0 meaning invalid** (the Kinect convention);
    ``intrinsics`` (:class:`csar_torchrl.envs.camera.CameraIntrinsics`) and ``distortion``
    (OpenCV ``k1, k2, p1, p2, k3``) describe the colour image as captured (distorted).
    """

    color: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    timestamp: float = 0.0


class RGBDCamera(abc.ABC):
    """An RGB-D camera whose depth is aligned to its colour image."""

    @property
    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics:
        """Colour intrinsics."""

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV distortion ``(k1, k2, p1, p2, k3)`` of the colour image (default none)."""
        return np.zeros(5)

    @abc.abstractmethod
    def capture(self) -> RGBDFrame:
        """Grab one aligned frame; raise :class:`CameraError` on failure."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device."""


@dataclass
class HardwareSet:
    """The drivers of one cell, as :class:`~csar_torchrl.envs.real.real_env.RealUR5Env` takes
    them.

    Attributes:
        arm, gripper, camera: the drivers (the arm is wrapped in a safety layer by the env).
        calibration: a :class:`~csar_torchrl.envs.real.calibration.CameraCalibration` or the
            path of its file.
        home_pose: where the arm waits while the camera looks. ``None``: the arm's pose at
            start, only if it is verified safe (top-down, inside the safety box, above the
            travel height by ``home_clearance``; see
            :class:`~csar_torchrl.envs.real.cell.hardware_backend.HardwareBackend`), else
            construction fails and asks for one.
        bin_slots: ``(x, y)`` put-down places outside the workspace.
        num_objects: objects in the cell (None: the env's ``num_objects``).
        object_radius: largest object footprint radius (metres; None: from the object size),
            the clearance the robot reset keeps around a put-down object.
        measure_heights: objects differ in height (cylinders, novel objects): the bin place /
            pick heights come from the height measured at each pick, not ``object_size``.
        reseed: ``f(seed)`` that re-seeds a simulated cell's own randomness (layout, noise,
            calibration error) and returns its new calibration; ``None`` for a robot.
        safety_limits: the cell's own measured
            :class:`~csar_torchrl.envs.real.safety.limits.SafetyLimits` (``None``:
            ``SafetyLimits.around`` the workspace). The env's ``safety_limits=`` wins over it.
        ground_truth: ``f()`` -> a simulated cell's
            :class:`~csar_torchrl.envs.sim.ground_truth.GroundTruth` (the hardware backend's
            optional ``ground_truth``); ``None`` for a robot.
    """

    arm: ArmDriver
    gripper: GripperDriver
    camera: RGBDCamera
    calibration: object = None
    home_pose: np.ndarray | None = None
    bin_slots: list | None = None
    num_objects: int | None = None
    object_radius: float | None = None
    measure_heights: bool = False
    reseed: object = None
    safety_limits: object = None
    ground_truth: object = None


class HardwareSource(abc.ABC):
    """Something that builds the drivers of a cell for one workspace (a simulated cell:
    :class:`~csar_torchrl.envs.real.simulated.hardware.SimulatedHardware`).

    :class:`~csar_torchrl.envs.real.real_env.RealUR5Env` takes one as ``hardware=``, checks that
    it was built for the env's workspace and uses its :meth:`hardware_set`; the caller keeps the
    source (e.g. to read a simulated cell's ground truth).
    """

    #: the heightmap grid the cell was built for
    workspace: object

    @abc.abstractmethod
    def hardware_set(self) -> HardwareSet:
        """The drivers, calibration, home and bin as the env takes them."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the cell."""

"""The real UR5 environment: drivers, safety layer, the cell, calibration, simulated hardware.

- :class:`RealUR5Env` (:mod:`~csar_torchrl.envs.real.real_env`): the shared suction env over
  :class:`HardwareBackend`; by default over :class:`SimulatedHardware` (a PyBullet cell with a
  :class:`RealityGap`).
- Interfaces every part codes against: :class:`ArmDriver`, :class:`GripperDriver`,
  :class:`RGBDCamera`, :class:`HardwareSet`, the hardware errors
  (:mod:`~csar_torchrl.envs.real.interfaces`); the SE(3) and UR5 kinematics maths
  (:mod:`~csar_torchrl.envs.real.se3`).
- :mod:`~csar_torchrl.envs.real.drivers`: the drivers (hardware packages imported lazily; a
  missing one raises an ``ImportError`` naming the extra): :class:`URRTDEArm` (``[ur]``),
  :class:`EPickSocketGripper`, :class:`EPickModbusGripper` (``[epick]``),
  :class:`ToolDigitalOutputGripper` (``[ur]``), :class:`AzureKinectCamera` (``[kinect]``),
  :class:`RealSenseCamera` (``[realsense]``), :class:`ReplayCamera`, :class:`StaticCamera`,
  :class:`KinematicArm`.
- :mod:`~csar_torchrl.envs.real.safety`: :class:`SafetyLayer` / :class:`SafetyGripper` /
  :class:`SafetyLimits` / :class:`UnsafeCommandError`.
- :mod:`~csar_torchrl.envs.real.cell`: :class:`HardwareBackend` and its parts (tool motion, the
  pick, bin slots, free-spot placement, reset policies, :class:`RealHeightmapProjector`); the
  backend's options :class:`PickOptions`, :class:`MotionOptions`, :class:`ResetOptions`,
  :class:`RecoveryOptions`, :class:`CellObjects`.
- :mod:`~csar_torchrl.envs.real.simulated`: :class:`SimulatedHardware`, :class:`RealityGap`.
- :mod:`~csar_torchrl.envs.real.calibration`: the calibration file (:class:`CameraCalibration`).
- :mod:`~csar_torchrl.envs.real.tools`: bring-up (``csar-bringup``) and the calibration
  procedures (:class:`BoardSpec`, ``csar-calibrate``).
"""

from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.cell import (
    CellObjects,
    HardwareBackend,
    MotionOptions,
    PickOptions,
    RealHeightmapProjector,
    RecoveryOptions,
    ResetOptions,
)
from csar_torchrl.envs.real.drivers import (
    AzureKinectCamera,
    EPickModbusGripper,
    EPickSocketGripper,
    KinematicArm,
    RealSenseCamera,
    ReplayCamera,
    StaticCamera,
    ToolDigitalOutputGripper,
    URRTDEArm,
    record_frames,
)
from csar_torchrl.envs.real.interfaces import (
    ArmDriver,
    ArmMotionError,
    ArmStatus,
    CameraError,
    GripperDriver,
    GripperError,
    HardwareError,
    HardwareSet,
    HardwareSource,
    ProtectiveStopError,
    RGBDCamera,
    RGBDFrame,
    RobotFaultError,
)
from csar_torchrl.envs.real.real_env import RealUR5Env
from csar_torchrl.envs.real.safety import (
    SafetyGripper,
    SafetyLayer,
    SafetyLimits,
    UnsafeCommandError,
)
from csar_torchrl.envs.real.simulated import RealityGap, SimulatedHardware
from csar_torchrl.envs.real.tools import BoardSpec

__all__ = [
    "ArmDriver",
    "ArmMotionError",
    "ArmStatus",
    "AzureKinectCamera",
    "BoardSpec",
    "CameraCalibration",
    "CameraError",
    "CellObjects",
    "EPickModbusGripper",
    "EPickSocketGripper",
    "GripperDriver",
    "GripperError",
    "HardwareBackend",
    "HardwareError",
    "HardwareSet",
    "HardwareSource",
    "KinematicArm",
    "MotionOptions",
    "PickOptions",
    "ProtectiveStopError",
    "RGBDCamera",
    "RGBDFrame",
    "RealHeightmapProjector",
    "RealSenseCamera",
    "RealUR5Env",
    "RealityGap",
    "RecoveryOptions",
    "ReplayCamera",
    "ResetOptions",
    "RobotFaultError",
    "SafetyGripper",
    "SafetyLayer",
    "SafetyLimits",
    "SimulatedHardware",
    "StaticCamera",
    "ToolDigitalOutputGripper",
    "URRTDEArm",
    "UnsafeCommandError",
    "record_frames",
]

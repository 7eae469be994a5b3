"""Hardware drivers of a real cell, each an :class:`~csar_torchrl.envs.real.interfaces.ArmDriver`,
:class:`~csar_torchrl.envs.real.interfaces.GripperDriver` or
:class:`~csar_torchrl.envs.real.interfaces.RGBDCamera`.

The hardware packages are imported when a driver is built; a missing one raises an
``ImportError`` naming the extra to install (:mod:`~csar_torchrl.envs.real.drivers._optional`).

- Arm: :class:`URRTDEArm` (``[ur]``, :mod:`~csar_torchrl.envs.real.drivers.ur_arm`);
  :class:`KinematicArm`, an arm without hardware
  (:mod:`~csar_torchrl.envs.real.drivers.kinematic_arm`).
- Grippers: :class:`EPickSocketGripper` (the URCap socket,
  :mod:`~csar_torchrl.envs.real.drivers.epick`), :class:`EPickModbusGripper` (``[epick]``,
  :mod:`~csar_torchrl.envs.real.drivers.epick_modbus`), :class:`ToolDigitalOutputGripper`
  (``[ur]``, :mod:`~csar_torchrl.envs.real.drivers.valve_gripper`).
- Cameras: :class:`AzureKinectCamera` (``[kinect]``), :class:`RealSenseCamera`
  (``[realsense]``), :class:`ReplayCamera` and :func:`record_frames`, :class:`StaticCamera`
  (:mod:`~csar_torchrl.envs.real.drivers.cameras`); their lens models
  (:mod:`~csar_torchrl.envs.real.drivers.lens`) and a rendered table scene
  (:mod:`~csar_torchrl.envs.real.drivers.synthetic`).
"""

from csar_torchrl.envs.real.drivers.cameras import (
    AzureKinectCamera,
    RealSenseCamera,
    ReplayCamera,
    StaticCamera,
    record_frames,
)
from csar_torchrl.envs.real.drivers.epick import EPickLogic, EPickSocketGripper
from csar_torchrl.envs.real.drivers.epick_modbus import EPickModbusGripper
from csar_torchrl.envs.real.drivers.kinematic_arm import KinematicArm
from csar_torchrl.envs.real.drivers.ur_arm import URRTDEArm
from csar_torchrl.envs.real.drivers.valve_gripper import ToolDigitalOutputGripper

__all__ = [
    "AzureKinectCamera",
    "EPickLogic",
    "EPickModbusGripper",
    "EPickSocketGripper",
    "KinematicArm",
    "RealSenseCamera",
    "ReplayCamera",
    "StaticCamera",
    "ToolDigitalOutputGripper",
    "URRTDEArm",
    "record_frames",
]

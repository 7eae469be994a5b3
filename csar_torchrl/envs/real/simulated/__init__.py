"""The stand-in cell: simulated hardware with a reality gap, wherever no robot is attached.

- :class:`SimulatedHardware` (:mod:`~csar_torchrl.envs.real.simulated.hardware`): a
  ``HardwareSource`` whose drivers (:class:`SimulatedArm`, :class:`SimulatedSuctionGripper`,
  :class:`SimulatedRGBDCamera`) implement the real drivers' interfaces.
- :class:`RealityGap` (:mod:`~csar_torchrl.envs.real.simulated.gap`): every number of the gap.
- :class:`SimulatedCell` (:mod:`~csar_torchrl.envs.real.simulated.cell`): the PyBullet world and
  UR5 model the drivers act on.
"""

from csar_torchrl.envs.real.simulated.cell import SimulatedCell
from csar_torchrl.envs.real.simulated.gap import RealityGap
from csar_torchrl.envs.real.simulated.hardware import (
    SIM_CELL_PADDING,
    SimulatedArm,
    SimulatedHardware,
    SimulatedRGBDCamera,
    SimulatedSuctionGripper,
)

__all__ = [
    "RealityGap",
    "SIM_CELL_PADDING",
    "SimulatedArm",
    "SimulatedCell",
    "SimulatedHardware",
    "SimulatedRGBDCamera",
    "SimulatedSuctionGripper",
]

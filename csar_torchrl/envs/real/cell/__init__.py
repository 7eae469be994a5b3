"""The cell: :class:`HardwareBackend`, the suction backend of
:class:`~csar_torchrl.envs.real.real_env.RealUR5Env` over a cell's drivers, and its parts.

- :class:`HardwareBackend` (:mod:`~csar_torchrl.envs.real.cell.hardware_backend`): the drivers
  behind the safety layer, observation, pick and reset.
- Its parts: :class:`ToolMotion` (moves, home, retreats, recovery;
  :mod:`~csar_torchrl.envs.real.cell.tool_motion`), :class:`SuctionPick` (the pick primitive;
  :mod:`~csar_torchrl.envs.real.cell.pick`), :class:`BinSlots` (the bin's bookkeeping;
  :mod:`~csar_torchrl.envs.real.cell.bin_slots`), :class:`FreeSpotPlanner` (free put-down
  spots; :mod:`~csar_torchrl.envs.real.cell.placement`), the reset policies
  (:mod:`~csar_torchrl.envs.real.cell.reset_policy`) and :class:`RealHeightmapProjector` (an
  RGB-D frame into heightmaps; :mod:`~csar_torchrl.envs.real.cell.real_heightmap`).
- Its options: :class:`CellObjects`, :class:`PickOptions`, :class:`MotionOptions`,
  :class:`ResetOptions`, :class:`RecoveryOptions`
  (:mod:`~csar_torchrl.envs.real.cell.backend_options`).
"""

from csar_torchrl.envs.real.cell.backend_options import (
    CellObjects,
    MotionOptions,
    PickOptions,
    RecoveryOptions,
    ResetOptions,
)
from csar_torchrl.envs.real.cell.bin_slots import BinSlots, cube_bin_slots
from csar_torchrl.envs.real.cell.hardware_backend import HardwareBackend
from csar_torchrl.envs.real.cell.pick import SuctionPick
from csar_torchrl.envs.real.cell.placement import FreeSpotPlanner
from csar_torchrl.envs.real.cell.real_heightmap import RealHeightmapProjector
from csar_torchrl.envs.real.cell.reset_policy import (
    NoReset,
    OperatorReset,
    ResetPolicy,
    RobotReset,
    make_reset_policy,
)
from csar_torchrl.envs.real.cell.tool_motion import ToolMotion

__all__ = [
    "BinSlots",
    "CellObjects",
    "FreeSpotPlanner",
    "HardwareBackend",
    "MotionOptions",
    "NoReset",
    "OperatorReset",
    "PickOptions",
    "RealHeightmapProjector",
    "RecoveryOptions",
    "ResetOptions",
    "ResetPolicy",
    "RobotReset",
    "SuctionPick",
    "ToolMotion",
    "cube_bin_slots",
    "make_reset_policy",
]

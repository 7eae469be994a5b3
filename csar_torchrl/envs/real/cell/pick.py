"""The suction pick primitive of the hardware backend, and putting a held object in the bin.

All arm moves are linear, tool top-down, through the safety layer:

1. above the suction point by ``approach_height``; 2. down to ``press_depth`` below the
surface the depth heightmap shows (the cup's bellows take it up); 3. suction on; 4. up by
``lift_height``; 5. success = the gripper still detects the object (``r_s``; the reward is
binary, no ground-truth centre exists); 6. a held object goes to the next free bin slot; 7. home.

A protective stop ends the pick as a failed transition flagged ``protective_stop`` after the
recovery; a failed move (:class:`~csar_torchrl.envs.real.interfaces.ArmMotionError`) as a
failed transition that needs a reset, after a release and a retreat home; any other fault
retreats the tool straight up and propagates.
"""

from __future__ import annotations

import logging

import numpy as np

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.cell.backend_options import CellObjects, PickOptions
from csar_torchrl.envs.real.cell.bin_slots import BinSlots
from csar_torchrl.envs.real.cell.tool_motion import ToolMotion
from csar_torchrl.envs.real.interfaces import ArmMotionError, ProtectiveStopError
from csar_torchrl.envs.suction_env import PickOutcome

__all__ = ["BIN_RELEASE_CLEARANCE", "MIN_MEASURED_HEIGHT", "SuctionPick"]

logger = logging.getLogger("csar_torchrl.envs.real.real_env")

#: an object is released this far above the place it is put down on (metres)
BIN_RELEASE_CLEARANCE = 0.005
#: a measured object height is never taken below this (metres; the heightmap's object threshold)
MIN_MEASURED_HEIGHT = 0.01


class SuctionPick:
    """One suction pick at a world point, the held object put in the bin.

    Args:
        motion: the tool's moves.
        bins: the bin's bookkeeping.
        workspace: the heightmap grid (its table height).

    Keyword Args:
        pick: the pick geometry.
        objects: the objects' heights (bin place / carry heights).
    """

    def __init__(self, motion: ToolMotion, bins: BinSlots, workspace: Workspace, *,
                 pick: PickOptions, objects: CellObjects):
        self.motion, self.bins, self.workspace = motion, bins, workspace
        self.options, self.objects = pick, objects

    def __call__(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        """One pick; a fault that is not a handled stop or failed move retreats up and
        propagates."""
        try:
            return self._pick(pixel, position)
        except Exception as err:  # GripperError, UnsafeCommandError, anything: up, then raise
            logger.warning("fault during a pick (%s: %s); retreating before it propagates",
                           type(err).__name__, err)
            self.motion.retreat_up(err)
            raise

    def _pick(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        m, o = self.motion, self.options
        x, y, z = (float(v) for v in position)
        info: dict = {"pixel": tuple(int(v) for v in pixel), "suction_z": z}
        try:
            m.move(m.pose(x, y, z + o.approach_height))
            m.move(m.pose(x, y, z - o.press_depth), descent=True)
            m.grip()
            m.move(m.pose(x, y, z + o.lift_height))
            success = m.held()
            if success:
                self.put_in_bin(z - self.workspace.table_z)
            else:
                m.release()
            m.go_home()
        except ProtectiveStopError as err:
            m.protective_stops += 1
            logger.warning("protective stop during a pick: %s", err)
            m.recover(err)
            return PickOutcome(False, protective_stop=True,
                               info={**info, "protective_stop": True, "error": str(err)})
        except ArmMotionError as err:
            logger.warning("arm motion failed during a pick: %s", err)
            m.retreat()
            return PickOutcome(False, needs_reset=True, info={**info, "error": str(err)})
        return PickOutcome(bool(success), distance=None, info=info)

    def held_height(self, measured: float) -> float:
        """The held object's height: measured (clamped to the objects' range) or the
        configured one."""
        if not self.objects.measure_heights:
            return float(self.objects.height)
        return float(min(max(measured, MIN_MEASURED_HEIGHT), self.objects.height))

    def put_in_bin(self, measured_height: float) -> None:
        """Put the held object down in the next free bin slot and rise above it."""
        m = self.motion
        k = self.bins.next_free()
        bx, by = self.bins[k]
        height = self.held_height(measured_height)
        top = self.workspace.table_z + height
        m.move(m.pose(bx, by, top + self.options.approach_height + self.objects.height))
        m.move(m.pose(bx, by, top + BIN_RELEASE_CLEARANCE), descent=True)
        m.release()
        self.bins.put(k, height=height)
        m.move(m.pose(bx, by, top + self.options.approach_height))

"""How a new episode gets the objects back from the bin: the robot, an operator, or nobody.

:class:`RobotReset` picks each object back out of its bin slot and puts it down at a random free
spot of the workspace (:class:`~csar_torchrl.envs.real.cell.placement.FreeSpotPlanner`). When no
spot fits, the arm goes home, the camera looks again (the objects put down so far then count with
their true outlines, not their circumscribed discs) and the cells are scanned once more; only
then :class:`~csar_torchrl.envs.real.interfaces.RobotFaultError` is raised. A bin pick whose seal
fails is tried again, up to ``ResetOptions.bin_pick_attempts`` times. :class:`OperatorReset`
asks a person and waits; :class:`NoReset` leaves the scene as it is. :func:`make_reset_policy`
builds the one ``ResetOptions.mode`` names.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.cell.backend_options import CellObjects, PickOptions, ResetOptions
from csar_torchrl.envs.real.cell.bin_slots import BinSlots
from csar_torchrl.envs.real.cell.pick import BIN_RELEASE_CLEARANCE
from csar_torchrl.envs.real.cell.placement import OBJECT_MIN_HEIGHT, FreeSpotPlanner
from csar_torchrl.envs.real.cell.tool_motion import ToolMotion
from csar_torchrl.envs.real.interfaces import ProtectiveStopError, RobotFaultError
from csar_torchrl.envs.suction_env import Heightmaps

__all__ = ["NoReset", "OperatorReset", "ResetPolicy", "RobotReset", "make_reset_policy"]

logger = logging.getLogger("csar_torchrl.envs.real.real_env")

#: an object is put down in the workspace from this far above its resting height (metres)
PUT_DOWN_CLEARANCE = 0.004


class ResetPolicy(abc.ABC):
    """Brings the objects in the bin back into the workspace.

    Attributes:
        bin_pick_failures: objects left in the bin because no bin pick sealed (robot only).
    """

    def __init__(self, bins: BinSlots):
        self.bins = bins
        self.bin_pick_failures = 0

    @abc.abstractmethod
    def reset(self) -> None:
        """Put the objects back (called only while the bin holds some)."""


class NoReset(ResetPolicy):
    """Leaves the scene as it is (``mode="none"``)."""

    def reset(self) -> None:
        """Nothing to do."""


class OperatorReset(ResetPolicy):
    """Asks a person to put the objects back and waits (``mode="operator"``)."""

    def __init__(self, bins: BinSlots, options: ResetOptions):
        super().__init__(bins)
        self.options = options

    def reset(self) -> None:
        """Prompt, wait, then count every object as back in the workspace."""
        self.options.prompt(
            f"[RealUR5Env] Put the {self.bins.count()} objects from the bin back into the "
            "workspace at random places (not touching), step back, then press Enter: "
        )
        self.bins.empty_all()


class RobotReset(ResetPolicy):
    """Puts each object from the bin down at a random free spot (``mode="robot"``).

    Args:
        bins: the bin's bookkeeping.
        motion: the tool's moves.
        planner: the free-spot planner.
        observe: captures the current heightmaps.
        workspace: the heightmap grid.

    Keyword Args:
        options: the reset options.
        pick: the pick geometry (the bin pick uses it too).
        objects: the objects' height, radius and count.

    """

    def __init__(self, bins: BinSlots, motion: ToolMotion, planner: FreeSpotPlanner,
                 observe: Callable[[], Heightmaps], workspace: Workspace, *,
                 options: ResetOptions, pick: PickOptions, objects: CellObjects):
        super().__init__(bins)
        self.motion, self.planner, self.observe, self.workspace = (motion, planner, observe,
                                                                    workspace)
        self.options, self.pick, self.objects = options, pick, objects

    def reset(self) -> None:
        """Reposition every object in the bin, then home."""
        logger.debug("robot reset: putting %d objects back", self.bins.count())
        self.planner.look(self.observe().depth[0])
        for k in self.bins.occupied():
            try:
                self.reposition(k)
            except ProtectiveStopError as err:
                self.motion.protective_stops += 1
                logger.warning("protective stop while repositioning an object: %s", err)
                self.motion.recover(err)
        self.motion.go_home()

    def reposition(self, k: int) -> None:
        """Pick the object of bin slot ``k`` and put it down at a free spot."""
        m, p = self.motion, self.pick
        bx, by = self.bins[k]
        height = self.bins.height(k, self.objects.height)
        top = self.workspace.table_z + height
        carry = self.workspace.table_z + self.objects.height + p.approach_height + height
        for attempt in range(self.options.bin_pick_attempts):  # a seal can fail once
            m.move(m.pose(bx, by, top + p.approach_height))
            m.move(m.pose(bx, by, top - p.press_depth), descent=True)
            m.grip()
            m.move(m.pose(bx, by, carry))
            if m.held():
                break
            m.release()
            logger.info("bin slot %d: no seal on attempt %d", k, attempt + 1)
        else:
            self.bin_pick_failures += 1
            logger.warning("could not pick the object back out of bin slot %d", k)
            return
        spot = self.planner.free_spot()
        if spot is None and self.planner.placed:
            # the objects put down so far count as discs; look again to see their outlines
            logger.debug("no free spot with the discs of %d put-down objects; looking again",
                         len(self.planner.placed))
            m.go_home()
            self.planner.look(self.observe().depth[0])
            spot = self.planner.free_spot()
        if spot is None:
            m.move(m.pose(bx, by, carry))
            m.move(m.pose(bx, by, top + BIN_RELEASE_CLEARANCE), descent=True)
            m.release()
            self._no_free_spot()
        x, y = spot
        m.move(m.pose(x, y, carry))
        m.move(m.pose(x, y, top + PUT_DOWN_CLEARANCE), descent=True)
        m.release()
        self.bins.take(k)
        self.planner.put_down(x, y)
        logger.debug("object from bin slot %d put down at (%.3f, %.3f)", k, x, y)
        m.move(m.pose(x, y, top + p.approach_height))

    def _no_free_spot(self) -> None:
        in_ws = self.objects.count - self.bins.count()
        r, margin = self.planner.object_radius, self.planner.margin
        raise RobotFaultError(
            f"no free spot left in the workspace to put an object down: {in_ws} of "
            f"{self.objects.count} objects are in it, each put-down needs a clearance of "
            f"{1000 * (r + margin):.0f} mm (footprint radius {1000 * r:.0f} mm + margin "
            f"{1000 * margin:.0f} mm) from everything higher than "
            f"{100 * OBJECT_MIN_HEIGHT:.0f} cm; clear the workspace, use fewer objects or a "
            "smaller placement_margin."
        )


def make_reset_policy(options: ResetOptions, bins: BinSlots, **robot) -> ResetPolicy:
    """The policy ``options.mode`` names; ``robot`` are :class:`RobotReset`'s other arguments
    (``motion``, ``planner``, ``observe``, ``workspace``, ``pick``, ``objects``)."""
    if options.mode == "none":
        return NoReset(bins)
    if options.mode == "operator":
        return OperatorReset(bins, options)
    return RobotReset(bins, robot.pop("motion"), robot.pop("planner"), robot.pop("observe"),
                      robot.pop("workspace"), options=options, **robot)

"""The tool's moves for the hardware backend, every one through the safety layer.

:class:`ToolMotion` turns ``(x, y, z)`` into top-down poses kept inside the safety box, moves
at travel or descent speed, goes home (up to the travel height first), and handles faults:
:meth:`~ToolMotion.retreat_up` (straight up after any fault), :meth:`~ToolMotion.retreat`
(release and home after a failed move) and :meth:`~ToolMotion.recover` (unlock a protective
stop, up to ``RecoveryOptions.max_attempts`` times, else
:class:`~csar_torchrl.envs.real.interfaces.RobotFaultError`).
"""

from __future__ import annotations

import logging

import numpy as np

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.cell.backend_options import MotionOptions, PickOptions, RecoveryOptions
from csar_torchrl.envs.real.interfaces import HardwareError, ProtectiveStopError, RobotFaultError
from csar_torchrl.envs.real.safety import SafetyLayer
from csar_torchrl.envs.real.safety.checks import finite6, read_twice
from csar_torchrl.envs.real.safety.gripper import SafetyGripper
from csar_torchrl.envs.real.se3 import top_down_pose

__all__ = ["ToolMotion"]

logger = logging.getLogger("csar_torchrl.envs.real.real_env")

#: targets stay this far below the safety box's top, so a clamped target is never refused (m)
CEILING_CLEARANCE = 0.002
#: a tool this close below the travel height counts as at it (metres)
HEIGHT_TOLERANCE = 1e-3


class ToolMotion:
    """Top-down tool moves, home, retreats and protective-stop recovery.

    Args:
        arm: the safety-wrapped arm.
        gripper: the safety-wrapped gripper.
        workspace: the heightmap grid (its table and ``max_height`` give the travel height).

    Keyword Args:
        home_pose: where the arm waits while the camera looks (UR pose).
        motion: speeds of travel and descent.
        pick: supplies ``grip_timeout``.
        recovery: protective-stop recovery attempts and timeout.

    Attributes:
        protective_stops: protective stops seen so far (a failed recovery attempt counts too).
    """

    def __init__(self, arm: SafetyLayer, gripper: SafetyGripper, workspace: Workspace, *,
                 home_pose: np.ndarray, motion: MotionOptions, pick: PickOptions,
                 recovery: RecoveryOptions):
        self.arm, self.gripper, self.workspace = arm, gripper, workspace
        self.home_pose = home_pose
        self.travel, self.descent = motion.travel, motion.descent
        self.grip_timeout = float(pick.grip_timeout)
        self.recovery = recovery
        self.dry_run = arm.dry_run
        self.protective_stops = 0

    @property
    def travel_height(self) -> float:
        """The height the tool travels at between picks (``table_z + max_height``)."""
        return float(self.workspace.table_z + self.workspace.max_height)

    # ------------------------------------------------------------------ poses and moves
    def pose(self, x, y, z) -> np.ndarray:
        """The top-down pose at ``(x, y, z)``, ``z`` clamped into the safety box."""
        lo, hi = self.arm.limits.box_min[2], self.arm.limits.box_max[2]
        return top_down_pose(x, y, float(min(max(z, lo), hi - CEILING_CLEARANCE)))

    def move(self, pose, *, descent: bool = False) -> None:
        """A linear move at travel (or descent) speed."""
        self.arm.move_linear(pose, **(self.descent if descent else self.travel))

    def grip(self) -> bool:
        """Suction on (nothing in a dry run)."""
        return False if self.dry_run else bool(self.gripper.grip(timeout=self.grip_timeout))

    def release(self) -> None:
        """Suction off (nothing in a dry run)."""
        if not self.dry_run:
            self.gripper.release()

    def held(self) -> bool:
        """Whether the gripper holds an object (``False`` in a dry run)."""
        return False if self.dry_run else bool(self.gripper.object_detected())

    def read_pose(self) -> np.ndarray:
        """The current TCP pose, read again once if unreadable; raise if still unknown."""
        p = read_twice(self.arm.get_tcp_pose, finite6)
        if p is None:
            raise HardwareError(
                "cannot read the arm's TCP pose (failed or non-finite twice); the robot's "
                "position is unknown: check the connection and jog the arm up on the pendant."
            )
        return p

    def go_home(self) -> None:
        """Up to a safe height, then home."""
        p = self.read_pose()
        if not p[2] >= self.travel_height - HEIGHT_TOLERANCE:
            self.move(self.pose(p[0], p[1], self.travel_height))
        self.move(top_down_pose(*self.home_pose[:3]))

    # ------------------------------------------------------------------ faults
    def retreat_up(self, cause: BaseException) -> None:
        """After a fault: the tool straight up to the travel height (slowly), best effort; a
        failure is logged and noted on ``cause``, which the caller re-raises."""
        try:
            p = self.read_pose()
            if not p[2] >= self.travel_height - HEIGHT_TOLERANCE:
                self.move(self.pose(p[0], p[1], self.travel_height), descent=True)
            logger.warning("retreated to the travel height after a fault: %s", cause)
        except Exception as err:  # noqa: BLE001 - the original fault propagates
            logger.error("could not retreat after %r: %s", cause, err)
            cause.add_note(
                f"[RealUR5Env] the retreat to the travel height failed too ({err}); the tool "
                "may still be near the table: jog it up on the teach pendant."
            )

    def retreat(self) -> None:
        """After a failed move: release (best effort), then home (best effort)."""
        for step in (self.release, self.go_home):
            try:
                step()
            except Exception as err:  # noqa: BLE001 - best effort; each step independent
                logger.warning("retreat: %s failed: %s", step.__name__, err)

    def recover(self, first_error: Exception) -> None:
        """Recover from a protective stop, up to ``recovery.max_attempts`` times."""
        last = first_error
        attempts = int(self.recovery.max_attempts)
        for attempt in range(1, attempts + 1):
            try:
                if not self.arm.recover_from_protective_stop(timeout=self.recovery.timeout):
                    raise ProtectiveStopError("the controller did not release the stop")
                self.release()
                self.go_home()
                logger.info("recovered from the protective stop (attempt %d)", attempt)
                return
            except ProtectiveStopError as err:
                self.protective_stops += 1
                last = err
                logger.warning("recovery attempt %d failed: %s", attempt, err)
        raise RobotFaultError(
            f"the robot did not recover from a protective stop after {attempts} attempts "
            f"(last: {last}); inspect the cell, clear the stop on the teach pendant and restart."
        ) from last

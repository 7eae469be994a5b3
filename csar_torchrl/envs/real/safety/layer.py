"""The safety layer between the policy and the hardware: every limit the real robot obeys.

:class:`SafetyLayer` is itself an :class:`~csar_torchrl.envs.real.interfaces.ArmDriver` that wraps
the real driver, and :class:`SafetyGripper` a
:class:`~csar_torchrl.envs.real.interfaces.GripperDriver` that wraps the gripper. The hardware
backend of :class:`~csar_torchrl.envs.real.real_env.RealUR5Env` builds both itself and keeps only
the wrappers, so no environment code path reaches a raw driver. Each command is checked *before*
it is sent; an unsafe one raises :class:`UnsafeCommandError` naming the violated limit and is
never sent.

The layer **fails closed**: anything it cannot verify is refused.

Where each part lives: the limits in :mod:`~csar_torchrl.envs.real.safety.limits`, the checks of
one command's numbers and of the arm's reads in :mod:`~csar_torchrl.envs.real.safety.checks`, the
joint-path check in :mod:`~csar_torchrl.envs.real.safety.joint_path`, the arm layer here and
:class:`SafetyGripper` in :mod:`~csar_torchrl.envs.real.safety.gripper`; ``SafetyLimits``,
``UnsafeCommandError`` and ``SafetyGripper`` are importable from here too (so that this file,
loaded by path as ``benchmarks/fuzz_safety.py --safety-file`` does, is a whole layer).

* Every :class:`SafetyLimits` field is validated at construction (finite, within a sane range,
  consistent); a NaN or infinite limit raises ``ValueError`` naming the field instead of
  switching its check off.
* Every comparison is written so that NaN refuses (``not (value <= limit)``): a command passes
  only when each check is positively true.
* Numbers must be real numbers (no strings, booleans, complex or object arrays) of the right
  shape; NaN, inf and overflowing values are refused. Whatever cannot be read as numbers (a
  tensor that requires grad, an ``__array__`` or ``__float__`` that raises, an integer too
  large for float64) is refused with :class:`UnsafeCommandError`, never another exception.
* Every argument is converted **once**, and the converted, checked value is what the arm or
  gripper receives (never the caller's object): an object whose ``__float__``, ``__array__`` or
  ``__iter__`` answers differently the second time cannot send an unchecked value.
* Rotation vectors longer than ``2*pi`` are refused before any maths (their norm can overflow
  to inf, and Rodrigues' formula then yields NaN); shorter ones are normalised with a scaled norm.
* A pose or joint read that fails or returns a non-finite value is *unknown*: it is read once
  more, and if it is still unknown the move is refused. The move-duration check is never
  skipped.
* Joint moves are checked at the arm's **real** TCP: the offset the arm reports
  (:meth:`ArmDriver.get_tcp_offset`), re-read before every move; if the arm changed its TCP
  since the layer was built (a control-script re-upload that lost ``setTcp``) every move is
  refused. An arm that cannot report its TCP needs ``SafetyLimits.tcp_offset``, else joint
  moves are refused; a ``SafetyLimits.tcp_offset`` that disagrees with the arm raises.

Checks, for every move:

* speed and acceleration finite, > 0 and within the caps;
* linear moves: the target TCP position inside the workspace box shrunk by ``margin`` on every
  side, at least ``min_height_above_table`` above the table, and the tool within
  ``orientation_tolerance`` of the fixed top-down orientation. The box is convex and the
  orientation ball is geodesically convex, so the whole straight-line path (and its slerped
  orientation) stays inside whenever the start does — and a path that starts outside can only
  enter, never leave;
* joint moves: joint limits; the target's TCP (forward kinematics + the arm's TCP offset) obeys
  the linear rules; and so does the path: interpolated joint configurations (at least
  ``joint_path_samples``), spaced so the TCP moves at most ``margin`` and the tool turns at most
  ``orientation_tolerance / 6`` between two, all keep the TCP inside the shrunk box and the
  tool within ``orientation_tolerance`` of top-down, the start included, with the turn between
  two samples allowed for (so the continuous path stays inside the workspace box and the tool
  within the tolerance all the way, not only at the target). An arm jogged outside the box or
  tilted beyond the tolerance gets no joint moves: a curved joint path from outside could enter
  and leave again; a linear move brings it back (a straight line into a convex box never leaves
  it, and the slerp into the orientation ball never leaves it);
* the estimated duration (trapezoidal profile over the translation and, for linear moves, the
  rotation angle) is at most ``max_move_time``, and the driver gets a timeout of at most
  ``max_move_time`` seconds;
* gripper commands: timeouts finite, > 0 and at most ``max_gripper_timeout``.

``dry_run=True`` logs every command (``logging`` at INFO and :attr:`SafetyLayer.command_log`)
instead of sending it; reads (pose, status) still go to the arm, and a dry-run
:class:`SafetyGripper` never calls the gripper at all. A layer's ``dry_run`` cannot be switched
off after construction. Run a dry run first on a new set-up.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from csar_torchrl.envs.real.interfaces import ArmDriver, ArmStatus, HardwareError
from csar_torchrl.envs.real.safety.checks import (
    as_positive,
    as_vector,
    finite6,
    move_duration,
    read_twice,
    rotvec_matrix,
)
from csar_torchrl.envs.real.safety.gripper import SafetyGripper as SafetyGripper
from csar_torchrl.envs.real.safety.joint_path import FLANGE_REACH, check_joint_path
from csar_torchrl.envs.real.safety.limits import (
    MAX_ROTVEC_NORM,
    SafetyLimits,
    UnsafeCommandError,
    scaled_norm,
)
from csar_torchrl.envs.real.se3 import (
    pose_to_matrix,
    rotation_angle_between,
    rotvec_to_matrix,
    ur5_forward_kinematics,
)

# SafetyGripper, SafetyLimits and UnsafeCommandError import from here too (re-exported, not
# documented twice)
__all__ = ["LoggedCommand", "SafetyLayer"]

logger = logging.getLogger("csar_torchrl.envs.real.safety")  # one logger for the layer's parts

#: the arm's reported TCP may drift by this much (metres / radians) before moves are refused
_TCP_TOLERANCE = 1e-4


@dataclass
class LoggedCommand:
    """One command seen by the safety layer (kept in dry-run mode)."""

    kind: str
    target: np.ndarray
    speed: float
    acceleration: float
    timeout: float
    extra: dict = field(default_factory=dict)


class SafetyLayer(ArmDriver):
    """An :class:`ArmDriver` that checks every command against :class:`SafetyLimits`.

    Args:
        arm: the driver that talks to the robot (ur_rtde, simulated hardware, ...).

    Keyword Args:
        limits: the limits to enforce (default :class:`SafetyLimits()`).
        dry_run: log commands instead of sending them (fixed for the layer's lifetime; see
            :meth:`as_dry_run`).
        kinematics: ``q [..., 6] -> T [..., 4, 4]`` base <- flange (default: UR5 DH).

    Raises:
        ValueError: the arm is already wrapped, is not an :class:`ArmDriver`, reports a
            non-finite TCP offset, or reports one that disagrees with ``limits.tcp_offset``.

    Examples:
        >>> from csar_torchrl.envs.real.safety import SafetyLayer, UnsafeCommandError
        >>> from csar_torchrl.envs.real.drivers.kinematic_arm import KinematicArm
        >>> safe = SafetyLayer(KinematicArm())
        >>> safe.move_linear([0.5, 0.0, 0.2, 3.14159265, 0.0, 0.0], speed=0.2, acceleration=0.5)
        >>> try:
        ...     safe.move_linear([0.5, 0.0, -0.1, 3.14159265, 0, 0], speed=0.2, acceleration=0.5)
        ... except UnsafeCommandError as err:
        ...     print("refused")
        refused
    """

    def __init__(
        self,
        arm: ArmDriver,
        *,
        limits: SafetyLimits | None = None,
        dry_run: bool = False,
        kinematics=None,
    ):
        if isinstance(arm, SafetyLayer):
            raise ValueError(
                "SafetyLayer: the arm is already wrapped; pass the raw driver once (use "
                "layer.as_dry_run() for a dry-run view of an existing layer)."
            )
        if not isinstance(arm, ArmDriver):
            raise ValueError(
                f"SafetyLayer needs an ArmDriver, got {type(arm).__name__}; implement "
                "csar_torchrl.envs.real.interfaces.ArmDriver."
            )
        if limits is not None and not isinstance(limits, SafetyLimits):
            raise ValueError(f"limits must be a SafetyLimits, got {type(limits).__name__}.")
        self.__arm = arm  # name-mangled: the env holds only this layer
        self.__limits = limits if limits is not None else SafetyLimits()
        self.__dry_run = bool(dry_run)
        self._kinematics = kinematics if kinematics is not None else ur5_forward_kinematics
        self._R_ref = rotvec_to_matrix(np.asarray(self.__limits.top_down_rotvec))
        self._arm_reports_tcp, tcp = self._initial_tcp_offset()
        self._tcp_offset = tcp
        self._T_flange_tcp = None if tcp is None else pose_to_matrix(tcp)
        reach = FLANGE_REACH + (0.0 if tcp is None else scaled_norm(tcp[:3]))
        self._reach = reach
        self.command_log: list[LoggedCommand] = []
        self.n_sent = 0
        self.n_refused = 0

    @property
    def limits(self) -> SafetyLimits:
        """The enforced limits (read-only)."""
        return self.__limits

    @property
    def dry_run(self) -> bool:
        """Whether commands are logged instead of sent (read-only)."""
        return self.__dry_run

    @property
    def tcp_offset(self) -> np.ndarray | None:
        """The TCP in the flange frame the joint checks use (``None``: unknown)."""
        return None if self._tcp_offset is None else self._tcp_offset.copy()

    def as_dry_run(self) -> SafetyLayer:
        """A dry-run layer over the same arm with the same limits (this one is unchanged)."""
        view = object.__new__(SafetyLayer)
        view.__dict__.update(self.__dict__)
        view._SafetyLayer__dry_run = True
        view.command_log, view.n_sent, view.n_refused = [], 0, 0
        return view

    # ------------------------------------------------------------------ TCP offset
    def _initial_tcp_offset(self) -> tuple[bool, np.ndarray | None]:
        try:
            reported = self.__arm.get_tcp_offset()
        except Exception as err:  # noqa: BLE001 - re-raised with the fix
            raise HardwareError(
                f"cannot read the TCP offset of {type(self.__arm).__name__} ({err}); the safety "
                "layer needs it to check moves at the real TCP: reconnect the arm."
            ) from err
        configured = self.__limits.tcp_offset
        if reported is None:
            return False, None if configured is None else np.asarray(configured, np.float64)
        tcp = self._valid_tcp(reported)
        if tcp is None:
            raise ValueError(
                f"the arm reports a TCP offset {reported!r} that is not 6 finite numbers; fix "
                "the driver or its setTcp value before moving."
            )
        if configured is not None and not np.all(np.abs(tcp - configured) <= _TCP_TOLERANCE):
            raise ValueError(
                f"SafetyLimits.tcp_offset {list(configured)} disagrees with the TCP the arm "
                f"reports {tcp.tolist()}; set the TCP on the arm (tcp_offset= of the driver) "
                "and drop SafetyLimits.tcp_offset, or make them equal."
            )
        return True, tcp

    @staticmethod
    def _valid_tcp(value) -> np.ndarray | None:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            return None
        if arr.shape != (6,) or not np.all(np.isfinite(arr)):
            return None
        if not (scaled_norm(arr[:3]) <= 1.0 and np.max(np.abs(arr[3:])) <= MAX_ROTVEC_NORM):
            return None
        return arr

    def _check_tcp_unchanged(self) -> None:
        """Re-read the arm's TCP; refuse if unknown or different from the checked one."""
        if not self._arm_reports_tcp:
            return
        now = read_twice(self.__arm.get_tcp_offset, self._valid_tcp)
        if now is None:
            raise UnsafeCommandError(
                "cannot read the arm's TCP offset (failed or non-finite twice), so the target "
                "cannot be checked; reconnect the arm."
            )
        if not np.all(np.abs(now - self._tcp_offset) <= _TCP_TOLERANCE):
            raise UnsafeCommandError(
                f"the arm's TCP offset changed from {self._tcp_offset.tolist()} to "
                f"{now.tolist()} (a control-script re-upload without setTcp?); refusing every "
                "move: set the TCP on the arm again."
            )

    # ------------------------------------------------------------------ checks
    def _check_position(self, p: np.ndarray, what: str) -> None:
        lo, hi = self.limits.box_min, self.limits.box_max
        if not p[2] >= lo[2]:
            raise UnsafeCommandError(
                f"{what} z={p[2]:.4f} m is below the minimum {lo[2]:.4f} m (table_z="
                f"{self.limits.table_z} + min_height_above_table="
                f"{self.limits.min_height_above_table}, or workspace_min z + margin); "
                "command a higher suction point."
            )
        for axis, name in enumerate("xyz"):
            if not (lo[axis] <= p[axis] <= hi[axis]):
                raise UnsafeCommandError(
                    f"{what} {name}={p[axis]:.4f} m is outside the workspace box "
                    f"[{lo[axis]:.4f}, {hi[axis]:.4f}] (workspace_min/max with margin "
                    f"{self.limits.margin} m); command a point inside the workspace."
                )

    def _check_orientation(self, R: np.ndarray, what: str) -> None:
        angle = float(rotation_angle_between(self._R_ref, R))
        if not angle <= self.limits.orientation_tolerance:
            raise UnsafeCommandError(
                f"{what} tool orientation is {math.degrees(angle):.2f} deg away from the fixed "
                f"top-down orientation (limit orientation_tolerance="
                f"{math.degrees(self.limits.orientation_tolerance):.2f} deg); command rotvec "
                f"{list(self.limits.top_down_rotvec)}."
            )

    def tcp_from_joints(self, q) -> np.ndarray:
        """TCP transform(s) ``[..., 4, 4]`` for joint angles ``q [..., 6]`` at the arm's TCP.

        Raises:
            UnsafeCommandError: the TCP offset is unknown (the arm cannot report it and
                ``SafetyLimits.tcp_offset`` is ``None``).
        """
        if self._T_flange_tcp is None:
            raise UnsafeCommandError(
                f"the TCP offset of {type(self.__arm).__name__} is unknown (it does not "
                "implement get_tcp_offset), so joint moves cannot be checked at the TCP; set "
                "SafetyLimits(tcp_offset=...) to the TCP configured on the robot, or move "
                "linearly."
            )
        return self._kinematics(np.asarray(q, dtype=np.float64)) @ self._T_flange_tcp

    def _timeout(self, timeout, duration: float) -> float:
        cap = self.limits.max_move_time
        if not duration <= cap:  # NaN refuses
            raise UnsafeCommandError(
                f"the move would take {duration:.4g} s, over max_move_time={cap} s (or its "
                "duration cannot be estimated); command a faster or shorter move."
            )
        if timeout is None:
            timeout = max(self.limits.default_timeout, 2.0 * duration + 1.0)
        t = as_positive(timeout, math.inf, "timeout", "max_move_time")
        return min(t, cap)

    def check_linear(self, pose, speed, acceleration, timeout=None) -> tuple:
        """Validate a linear move; returns the sanitised ``(pose, speed, acc, timeout)``."""
        pose = as_vector(pose, 6, "pose")
        speed = as_positive(speed, self.limits.max_linear_speed, "speed", "max_linear_speed")
        acc = as_positive(
            acceleration,
            self.limits.max_linear_acceleration,
            "acceleration",
            "max_linear_acceleration",
        )
        self._check_position(pose[:3], "target")
        R_target = rotvec_matrix(pose[3:], "target")
        self._check_orientation(R_target, "target")
        self._check_tcp_unchanged()
        start = read_twice(self.__arm.get_tcp_pose, finite6)
        if start is None:
            raise UnsafeCommandError(
                "cannot read the current TCP pose (failed or non-finite twice), so the move's "
                "path and duration cannot be checked; reconnect the arm before moving."
            )
        distance = scaled_norm(pose[:3] - start[:3])
        if float(np.max(np.abs(start[3:]))) <= MAX_ROTVEC_NORM:
            turn = float(rotation_angle_between(rotvec_to_matrix(start[3:]), R_target))
        else:  # an odd reading: assume the longest turn
            turn = math.pi
        duration = max(move_duration(distance, speed, acc), move_duration(turn, speed, acc))
        t = self._timeout(timeout, duration)
        return pose, speed, acc, t

    def check_joint(self, q, speed, acceleration, timeout=None) -> tuple:
        """Validate a joint move; returns the sanitised ``(q, speed, acc, timeout)``.

        The target obeys the linear rules at the arm's TCP, and so does the whole joint-space
        path from the arm's current joints: the TCP inside the box and the tool within
        ``orientation_tolerance`` of top-down all the way
        (:func:`~csar_torchrl.envs.real.safety.joint_path.check_joint_path`).
        """
        q = as_vector(q, 6, "q")
        speed = as_positive(speed, self.limits.max_joint_speed, "speed", "max_joint_speed")
        acc = as_positive(
            acceleration, self.limits.max_joint_acceleration, "acceleration",
            "max_joint_acceleration",
        )
        self._check_joint_limits(q)
        T = self.tcp_from_joints(q)
        self._check_position(T[:3, 3], "joint-move target TCP")
        self._check_orientation(T[:3, :3], "joint-move target TCP")
        self._check_tcp_unchanged()
        q0 = read_twice(self.__arm.get_joint_positions, finite6)
        if q0 is None:
            raise UnsafeCommandError(
                "cannot read the current joint positions (failed or non-finite twice), so the "
                "joint path cannot be checked; reconnect the arm before joint moves."
            )
        check_joint_path(q0, q, limits=self.limits, reach=self._reach, R_ref=self._R_ref,
                         tcp_from_joints=self.tcp_from_joints)
        distance = float(np.max(np.abs(q - q0)))
        t = self._timeout(timeout, move_duration(distance, speed, acc))
        return q, speed, acc, t

    def _check_joint_limits(self, q: np.ndarray) -> None:
        jmin, jmax = np.asarray(self.limits.joint_min), np.asarray(self.limits.joint_max)
        bad = np.nonzero(~((q >= jmin) & (q <= jmax)))[0]
        if bad.size:
            i = int(bad[0])
            raise UnsafeCommandError(
                f"joint {i} target {q[i]:.4f} rad is outside joint limits "
                f"[{jmin[i]:.4f}, {jmax[i]:.4f}]; command a reachable configuration."
            )

    # ------------------------------------------------------------------ ArmDriver
    def _refuse(self, err: UnsafeCommandError):
        self.n_refused += 1
        logger.warning("SafetyLayer refused a command: %s", err)
        raise err

    def move_linear(self, pose, *, speed, acceleration, timeout=None) -> None:
        """Check, then send (or log in dry run) a linear move."""
        try:
            pose, speed, acc, t = self.check_linear(pose, speed, acceleration, timeout)
        except UnsafeCommandError as err:
            self._refuse(err)
        if self.dry_run:
            self.command_log.append(LoggedCommand("move_linear", pose, speed, acc, t))
            logger.info("[dry run] move_linear %s speed=%.3f acc=%.3f", pose.tolist(), speed, acc)
            return
        self.n_sent += 1
        self.__arm.move_linear(pose, speed=speed, acceleration=acc, timeout=t)

    def move_joint(self, q, *, speed, acceleration, timeout=None) -> None:
        """Check, then send (or log in dry run) a joint move."""
        try:
            q, speed, acc, t = self.check_joint(q, speed, acceleration, timeout)
        except UnsafeCommandError as err:
            self._refuse(err)
        if self.dry_run:
            self.command_log.append(LoggedCommand("move_joint", q, speed, acc, t))
            logger.info("[dry run] move_joint %s speed=%.3f acc=%.3f", q.tolist(), speed, acc)
            return
        self.n_sent += 1
        self.__arm.move_joint(q, speed=speed, acceleration=acc, timeout=t)

    def get_tcp_pose(self) -> np.ndarray:
        """Current TCP pose (read from the arm)."""
        return self.__arm.get_tcp_pose()

    def get_joint_positions(self) -> np.ndarray:
        """Current joint angles (read from the arm)."""
        return self.__arm.get_joint_positions()

    def get_tcp_offset(self) -> np.ndarray | None:
        """The arm's active TCP offset (read from the arm; :attr:`tcp_offset` is the one the
        checks use, and moves are refused while the two differ)."""
        return self.__arm.get_tcp_offset()

    def get_status(self) -> ArmStatus:
        """Robot and safety status (read from the arm)."""
        return self.__arm.get_status()

    def is_protective_stopped(self) -> bool:
        """True while the arm is protective-stopped."""
        return self.__arm.is_protective_stopped()

    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        """Forward recovery to the arm with the checked timeout, a finite float > 0 (never in
        dry run)."""
        try:
            t = as_positive(timeout, math.inf, "recovery timeout", "a finite timeout")
        except UnsafeCommandError as err:
            self._refuse(err)
        if self.dry_run:
            logger.info("[dry run] recover_from_protective_stop")
            return True
        return self.__arm.recover_from_protective_stop(timeout=t)

    def stop(self) -> None:
        """Stopping is always allowed."""
        self.__arm.stop()

    def close(self) -> None:
        """Close the wrapped driver."""
        self.__arm.close()

    def __repr__(self) -> str:
        return (
            f"SafetyLayer(arm={type(self.__arm).__name__}, dry_run={self.dry_run}, "
            f"sent={self.n_sent}, refused={self.n_refused})"
        )


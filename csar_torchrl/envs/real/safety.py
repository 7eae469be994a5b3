"""The safety layer between the policy and the arm: every limit the real robot obeys, in one place.

:class:`SafetyLayer` is itself an :class:`~csar_torchrl.envs.real.interfaces.ArmDriver` that wraps
the real driver. The hardware backend of :class:`~csar_torchrl.envs.real.real_env.RealUR5Env`
builds it itself and keeps only the wrapped arm, so no environment code path reaches the raw
driver. Each command is checked *before* it is sent; an unsafe one raises
:class:`UnsafeCommandError` naming the violated limit and is never sent.

Checks, for every move:

* finite numbers of the right shape; speed and acceleration within caps (and > 0);
* linear moves: the target TCP position inside the workspace box shrunk by ``margin`` on every
  side, at least ``min_height_above_table`` above the table, and the tool within
  ``orientation_tolerance`` of the fixed top-down orientation. The box is convex and the
  orientation ball is geodesically convex, so the whole straight-line path (and its slerped
  orientation) stays inside whenever the start does — and a path that starts outside can only
  enter, never leave;
* joint moves: joint limits; the target's TCP (forward kinematics + TCP offset) obeys the linear
  rules; and interpolated joint configurations, spaced so the TCP moves at most ``margin``
  between two, keep the TCP inside the shrunk box from the first sample that is inside onwards
  (so the continuous path stays inside the workspace box; a joint path may bring an arm that
  was jogged outside back in, but may never take it out);
* the estimated duration (trapezoidal profile) is under ``max_move_time``, and the driver gets a
  timeout of at most ``max_move_time`` seconds.

``dry_run=True`` logs every command (``logging`` at INFO and :attr:`SafetyLayer.command_log`)
instead of sending it; reads (pose, status) still go to the arm. Run a dry run first on a new
set-up.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from csar_torchrl.envs.real.interfaces import ArmDriver, ArmStatus
from csar_torchrl.envs.real.transforms import (
    TOP_DOWN_ROTVEC,
    pose_to_matrix,
    rotation_angle_between,
    rotvec_to_matrix,
    ur5_forward_kinematics,
)

logger = logging.getLogger(__name__)

#: an upper bound on the distance from any UR5 joint axis to the TCP (0.85 m reach + tool)
_REACH = 1.2


class UnsafeCommandError(ValueError):
    """A command violates a safety limit; it was not sent to the arm."""


@dataclass(frozen=True)
class SafetyLimits:
    """Every limit the safety layer enforces (robot base frame, metres, radians, seconds).

    Defaults fit the paper's 0.448 m workspace centred at ``(0.45, 0.0)`` in front of a UR5
    with the table top at ``z = 0``; measure ``table_z`` and the box in your cell, or build them
    with :meth:`around`.
    """

    workspace_min: tuple[float, float, float] = (0.20, -0.30, 0.0)
    workspace_max: tuple[float, float, float] = (0.70, 0.30, 0.60)
    margin: float = 0.01
    table_z: float = 0.0
    min_height_above_table: float = 0.005
    top_down_rotvec: tuple[float, float, float] = tuple(TOP_DOWN_ROTVEC.tolist())
    orientation_tolerance: float = math.radians(3.0)
    max_linear_speed: float = 0.5
    max_linear_acceleration: float = 1.2
    max_joint_speed: float = 1.05
    max_joint_acceleration: float = 1.4
    joint_min: tuple[float, ...] = (-2 * math.pi,) * 6
    joint_max: tuple[float, ...] = (2 * math.pi,) * 6
    max_move_time: float = 15.0
    default_timeout: float = 10.0
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    joint_path_samples: int = 16

    def __post_init__(self):
        lo, hi = np.asarray(self.workspace_min), np.asarray(self.workspace_max)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi - lo <= 2 * self.margin):
            raise ValueError(
                f"SafetyLimits: workspace_min {self.workspace_min} must be below workspace_max "
                f"{self.workspace_max} by more than 2*margin ({2 * self.margin}) on each axis; "
                "fix the box or reduce the margin."
            )
        if self.margin < 0 or self.min_height_above_table < 0:
            raise ValueError("SafetyLimits: margin and min_height_above_table must be >= 0.")

    @property
    def box_min(self) -> np.ndarray:
        """The allowed TCP box's lower corner (workspace shrunk by margin, above the table)."""
        lo = np.asarray(self.workspace_min, dtype=np.float64) + self.margin
        lo[2] = max(lo[2], self.table_z + self.min_height_above_table)
        return lo

    @property
    def box_max(self) -> np.ndarray:
        """The allowed TCP box's upper corner."""
        return np.asarray(self.workspace_max, dtype=np.float64) - self.margin

    @classmethod
    def around(
        cls, workspace, *, points=(), padding: float = 0.03, height: float = 0.45, **kwargs
    ) -> SafetyLimits:
        """A box over a :class:`~csar_torchrl.envs.heightmap.Workspace` (and extra ``points``
        such as the home pose and the bin), ``padding`` wider on each side and ``height``
        above its table; other limits from ``kwargs``."""
        (x0, x1), (y0, y1), (z0, _) = workspace.bounds
        pts = np.array([[x0, y0], [x1, y1]] + [list(p)[:2] for p in points], dtype=np.float64)
        lo, hi = pts.min(0) - padding, pts.max(0) + padding
        return cls(workspace_min=(float(lo[0]), float(lo[1]), float(z0)),
                   workspace_max=(float(hi[0]), float(hi[1]), float(z0 + height)),
                   table_z=float(z0), **kwargs)

    def with_(self, **changes) -> SafetyLimits:
        """A copy with some fields changed."""
        return replace(self, **changes)


def _as_vector(value, n: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise UnsafeCommandError(
            f"{name} must be {n} numbers, got {value!r}; pass a list/array of {n} floats."
        ) from err
    if arr.shape != (n,):
        raise UnsafeCommandError(
            f"{name} must have shape ({n},), got {arr.shape}; pass exactly {n} floats."
        )
    if not np.all(np.isfinite(arr)):
        raise UnsafeCommandError(f"{name} contains NaN or inf: {arr.tolist()}; refusing to move.")
    return arr


def _as_positive(value, cap: float, name: str, limit_name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise UnsafeCommandError(f"{name} must be a number, got {value!r}.") from err
    if not math.isfinite(v) or v <= 0:
        raise UnsafeCommandError(f"{name} must be a finite number > 0, got {value!r}.")
    if v > cap:
        raise UnsafeCommandError(
            f"{name} {v:.4g} exceeds the limit {limit_name}={cap:.4g}; command a slower move "
            f"or raise SafetyLimits.{limit_name} deliberately."
        )
    return v


def _move_duration(distance: float, speed: float, acceleration: float) -> float:
    """Trapezoidal (or triangular) profile duration."""
    if distance <= 0:
        return 0.0
    if distance <= speed * speed / acceleration:  # never reaches cruise speed
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / speed + speed / acceleration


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
        dry_run: log commands instead of sending them.
        kinematics: ``q [..., 6] -> T [..., 4, 4]`` base <- flange (default: UR5 DH).

    Examples:
        >>> from csar_torchrl.envs.real.safety import SafetyLayer, UnsafeCommandError
        >>> from csar_torchrl.envs.real.kinematic_arm import KinematicArm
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
            raise ValueError("SafetyLayer: the arm is already wrapped; pass the raw driver once.")
        if not isinstance(arm, ArmDriver):
            raise ValueError(
                f"SafetyLayer needs an ArmDriver, got {type(arm).__name__}; implement "
                "csar_torchrl.envs.real.interfaces.ArmDriver."
            )
        self.__arm = arm  # name-mangled: the env holds only this layer
        self.limits = limits if limits is not None else SafetyLimits()
        self.dry_run = bool(dry_run)
        self._kinematics = kinematics if kinematics is not None else ur5_forward_kinematics
        self._R_ref = rotvec_to_matrix(np.asarray(self.limits.top_down_rotvec))
        self._T_flange_tcp = pose_to_matrix(np.asarray(self.limits.tcp_offset, dtype=np.float64))
        self.command_log: list[LoggedCommand] = []
        self.n_sent = 0
        self.n_refused = 0

    # ------------------------------------------------------------------ checks
    def _check_position(self, p: np.ndarray, what: str) -> None:
        lo, hi = self.limits.box_min, self.limits.box_max
        if p[2] < lo[2]:
            raise UnsafeCommandError(
                f"{what} z={p[2]:.4f} m is below the minimum {lo[2]:.4f} m (table_z="
                f"{self.limits.table_z} + min_height_above_table="
                f"{self.limits.min_height_above_table}, or workspace_min z + margin); "
                "command a higher suction point."
            )
        for axis, name in enumerate("xyz"):
            if p[axis] < lo[axis] or p[axis] > hi[axis]:
                raise UnsafeCommandError(
                    f"{what} {name}={p[axis]:.4f} m is outside the workspace box "
                    f"[{lo[axis]:.4f}, {hi[axis]:.4f}] (workspace_min/max with margin "
                    f"{self.limits.margin} m); command a point inside the workspace."
                )

    def _check_orientation(self, R: np.ndarray, what: str) -> None:
        angle = float(rotation_angle_between(self._R_ref, R))
        if angle > self.limits.orientation_tolerance:
            raise UnsafeCommandError(
                f"{what} tool orientation is {math.degrees(angle):.2f} deg away from the fixed "
                f"top-down orientation (limit orientation_tolerance="
                f"{math.degrees(self.limits.orientation_tolerance):.2f} deg); command rotvec "
                f"{list(self.limits.top_down_rotvec)}."
            )

    def tcp_from_joints(self, q) -> np.ndarray:
        """TCP transform(s) ``[..., 4, 4]`` for joint angles ``q [..., 6]``."""
        return self._kinematics(np.asarray(q, dtype=np.float64)) @ self._T_flange_tcp

    def _timeout(self, timeout, duration: float) -> float:
        cap = self.limits.max_move_time
        if duration > cap:
            raise UnsafeCommandError(
                f"the move would take {duration:.2f} s, over max_move_time={cap} s; "
                "command a faster or shorter move."
            )
        if timeout is None:
            timeout = max(self.limits.default_timeout, 2.0 * duration + 1.0)
        t = _as_positive(timeout, math.inf, "timeout", "max_move_time")
        return min(t, cap)

    def check_linear(self, pose, speed, acceleration, timeout=None) -> tuple:
        """Validate a linear move; returns the sanitised ``(pose, speed, acc, timeout)``."""
        pose = _as_vector(pose, 6, "pose")
        speed = _as_positive(speed, self.limits.max_linear_speed, "speed", "max_linear_speed")
        acc = _as_positive(
            acceleration,
            self.limits.max_linear_acceleration,
            "acceleration",
            "max_linear_acceleration",
        )
        self._check_position(pose[:3], "target")
        self._check_orientation(rotvec_to_matrix(pose[3:]), "target")
        try:
            start = np.asarray(self.get_tcp_pose(), dtype=np.float64)[:3]
            distance = float(np.linalg.norm(pose[:3] - start))
        except Exception:  # noqa: BLE001 - unknown start: assume the longest path in the box
            distance = float(np.linalg.norm(self.limits.box_max - self.limits.box_min))
        t = self._timeout(timeout, _move_duration(distance, speed, acc))
        return pose, speed, acc, t

    def check_joint(self, q, speed, acceleration, timeout=None) -> tuple:
        """Validate a joint move; returns the sanitised ``(q, speed, acc, timeout)``."""
        q = _as_vector(q, 6, "q")
        speed = _as_positive(speed, self.limits.max_joint_speed, "speed", "max_joint_speed")
        acc = _as_positive(
            acceleration, self.limits.max_joint_acceleration, "acceleration",
            "max_joint_acceleration",
        )
        jmin, jmax = np.asarray(self.limits.joint_min), np.asarray(self.limits.joint_max)
        bad = np.nonzero((q < jmin) | (q > jmax))[0]
        if bad.size:
            i = int(bad[0])
            raise UnsafeCommandError(
                f"joint {i} target {q[i]:.4f} rad is outside joint limits "
                f"[{jmin[i]:.4f}, {jmax[i]:.4f}]; command a reachable configuration."
            )
        T = self.tcp_from_joints(q)
        self._check_position(T[:3, 3], "joint-move target TCP")
        self._check_orientation(T[:3, :3], "joint-move target TCP")
        try:
            q0 = np.asarray(self.get_joint_positions(), dtype=np.float64)
            if q0.shape != (6,) or not np.all(np.isfinite(q0)):
                raise ValueError
        except Exception as err:  # noqa: BLE001
            raise UnsafeCommandError(
                "cannot read the current joint positions, so the joint path cannot be checked; "
                "reconnect the arm before joint moves."
            ) from err
        # Samples close enough that the TCP (<= _REACH m from any joint axis) moves at most
        # ``margin`` between two of them: the checked samples lie in the box shrunk by margin,
        # so the continuous path stays inside the workspace box itself.
        travel = float(np.sum(np.abs(q - q0))) * _REACH
        n = max(int(self.limits.joint_path_samples),
                int(math.ceil(travel / max(self.limits.margin, 1e-3))) + 1)
        n = min(n, 5000)
        s = np.linspace(0.0, 1.0, n)[:, None]
        path = self.tcp_from_joints(q0[None] + s * (q - q0)[None])[:, :3, 3]
        lo, hi = self.limits.box_min, self.limits.box_max
        inside = np.all((path >= lo) & (path <= hi), axis=1)
        first_in = int(np.argmax(inside)) if inside.any() else n
        if not np.all(inside[first_in:]):
            k = first_in + int(np.argmin(inside[first_in:]))
            raise UnsafeCommandError(
                f"the joint path leaves the workspace box at {k}/{n - 1} of the way (TCP at "
                f"{np.round(path[k], 4).tolist()}); move in shorter steps or linearly."
            )
        distance = float(np.max(np.abs(q - q0)))
        t = self._timeout(timeout, _move_duration(distance, speed, acc))
        return q, speed, acc, t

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

    def get_status(self) -> ArmStatus:
        """Robot and safety status (read from the arm)."""
        return self.__arm.get_status()

    def is_protective_stopped(self) -> bool:
        """True while the arm is protective-stopped."""
        return self.__arm.is_protective_stopped()

    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        """Forward recovery to the arm (never in dry run)."""
        if self.dry_run:
            logger.info("[dry run] recover_from_protective_stop")
            return True
        return self.__arm.recover_from_protective_stop(timeout=timeout)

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

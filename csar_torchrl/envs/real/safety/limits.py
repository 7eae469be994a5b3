"""The numbers the safety layer enforces: :class:`SafetyLimits`, validated at construction.

Every field is checked when a :class:`SafetyLimits` is built (finite, within a sane range,
consistent with the others); a NaN or infinite limit raises ``ValueError`` naming the field
instead of switching its check off. :class:`UnsafeCommandError` is what the layer raises for a
command it refuses. The checks themselves are in :mod:`~csar_torchrl.envs.real.safety.checks`
(commands) and :mod:`~csar_torchrl.envs.real.safety` (the arm layer).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields, replace

import numpy as np

from csar_torchrl.envs.real.se3 import TOP_DOWN_ROTVEC

__all__ = ["MAX_ROTVEC_NORM", "SafetyLimits", "UnsafeCommandError", "scaled_norm"]

#: rotation vectors longer than this are refused (UR reports angles <= pi)
MAX_ROTVEC_NORM = 2.0 * math.pi

# ur_rtde's own argument ranges (rtde_control_interface.h): the sane upper end of each cap
_UR_TOOL_SPEED_MAX = 3.0
_UR_TOOL_ACCELERATION_MAX = 150.0
_UR_JOINT_SPEED_MAX = 3.14
_UR_JOINT_ACCELERATION_MAX = 40.0
_UR_JOINT_RANGE = 2.0 * math.pi + 1e-6

#: :meth:`SafetyLimits.around`'s default ``(x, y)`` padding beside the workspace (metres): room
#: for a home on the robot's side (x) and bin rows beside the workspace's y edges
DEFAULT_AROUND_PADDING = (0.1, 0.2)
#: the most :meth:`SafetyLimits.around` pads on a side; a wider cell gives its own box
MAX_AROUND_PADDING = 0.3


class UnsafeCommandError(ValueError):
    """A command violates a safety limit (or cannot be verified); it was not sent."""



# ---------------------------------------------------------------------- validation of limits
def _limit_scalar(name: str, value, lo: float, hi: float, *, lo_open: bool, unit: str) -> float:
    ok_type = isinstance(value, numbers.Real) and not isinstance(value, bool)
    v = float(value) if ok_type else math.nan
    above = (v > lo) if lo_open else (v >= lo)
    if not (ok_type and above and v <= hi):  # NaN fails every comparison
        bracket = "(" if lo_open else "["
        raise ValueError(
            f"SafetyLimits.{name} must be a finite number in {bracket}{lo:g}, {hi:g}] {unit}, "
            f"got {value!r}; set SafetyLimits({name}=...) to a measured value for your cell."
        )
    return v


def _limit_vector(name: str, value, n: int, bound: float, unit: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value)
        ok = arr.shape == (n,) and arr.dtype.kind in "fiu"
        arr = arr.astype(np.float64) if ok else np.full(n, np.nan)
    except (TypeError, ValueError):
        arr, ok = np.full(n, np.nan), False
    if not (ok and np.all(np.abs(arr) <= bound)):
        raise ValueError(
            f"SafetyLimits.{name} must be {n} finite numbers with |value| <= {bound:g} {unit}, "
            f"got {value!r}; pass a tuple of {n} floats."
        )
    return tuple(float(v) for v in arr)


def scaled_norm(v: np.ndarray) -> float:
    """Euclidean norm that does not overflow or underflow for finite input of any size.

    Examples:
        >>> scaled_norm(np.array([3e300, 4e300]))
        5e+300
    """
    m = float(np.max(np.abs(v))) if v.size else 0.0
    if m == 0.0 or not math.isfinite(m):
        return m
    return m * math.sqrt(float(np.sum((v / m) ** 2)))


@dataclass(frozen=True)
class SafetyLimits:
    """Every limit the safety layer enforces (robot base frame, metres, radians, seconds).

    Defaults fit the paper's 0.448 m workspace centred at ``(0.45, 0.0)`` in front of a UR5
    with the table top at ``z = 0``; measure ``table_z`` and the box in your cell, or build them
    with :meth:`around`. Every field is validated at construction: a non-finite or out-of-range
    value raises ``ValueError`` naming the field.

    Attributes:
        workspace_min, workspace_max: the box the TCP must stay in.
        margin: the box is shrunk by this much on every side for targets (0 to 0.2 m).
        table_z, min_height_above_table: targets at least this high above the table.
        top_down_rotvec, orientation_tolerance: the fixed tool orientation and the allowed
            deviation (0 to 90 degrees).
        max_linear_speed, max_linear_acceleration, max_joint_speed, max_joint_acceleration:
            caps on commanded values (at most ur_rtde's own ranges: 3 m/s, 150 m/s^2,
            3.14 rad/s, 40 rad/s^2).
        joint_min, joint_max: joint limits (within the UR5's +-2 pi).
        max_move_time, default_timeout: the longest allowed move and the default timeout.
        tcp_offset: the TCP in the flange frame assumed for joint-move checks when the arm
            cannot report its own (``None``: joint moves are refused on such an arm). If the arm
            reports a different one the layer refuses to start.
        joint_path_samples: minimum interpolated configurations checked per joint move.
        max_gripper_timeout: the longest allowed gripper timeout (seconds).

    Examples:
        >>> SafetyLimits(margin=0.02).box_min.round(3).tolist()
        [0.22, -0.28, 0.02]
        >>> try:
        ...     SafetyLimits(margin=float("nan"))
        ... except ValueError as err:
        ...     print(str(err).split(" must")[0])
        SafetyLimits.margin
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
    tcp_offset: tuple[float, ...] | None = None
    joint_path_samples: int = 16
    max_gripper_timeout: float = 30.0

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        put("workspace_min", _limit_vector("workspace_min", self.workspace_min, 3, 5.0, "m"))
        put("workspace_max", _limit_vector("workspace_max", self.workspace_max, 3, 5.0, "m"))
        scalars = {  # name: (lo, hi, lo_open, unit)
            "margin": (0.0, 0.2, False, "m"),
            "table_z": (-5.0, 5.0, False, "m"),
            "min_height_above_table": (0.0, 1.0, False, "m"),
            "orientation_tolerance": (0.0, math.pi / 2, True, "rad"),
            "max_linear_speed": (0.0, _UR_TOOL_SPEED_MAX, True, "m/s"),
            "max_linear_acceleration": (0.0, _UR_TOOL_ACCELERATION_MAX, True, "m/s^2"),
            "max_joint_speed": (0.0, _UR_JOINT_SPEED_MAX, True, "rad/s"),
            "max_joint_acceleration": (0.0, _UR_JOINT_ACCELERATION_MAX, True, "rad/s^2"),
            "max_move_time": (0.0, 3600.0, True, "s"),
            "default_timeout": (0.0, 3600.0, True, "s"),
            "max_gripper_timeout": (0.0, 600.0, True, "s"),
        }
        for name, (lo, hi, lo_open, unit) in scalars.items():
            put(name, _limit_scalar(name, getattr(self, name), lo, hi, lo_open=lo_open,
                                    unit=unit))
        put("top_down_rotvec",
            _limit_vector("top_down_rotvec", self.top_down_rotvec, 3, MAX_ROTVEC_NORM, "rad"))
        put("joint_min", _limit_vector("joint_min", self.joint_min, 6, _UR_JOINT_RANGE, "rad"))
        put("joint_max", _limit_vector("joint_max", self.joint_max, 6, _UR_JOINT_RANGE, "rad"))
        if self.tcp_offset is not None:
            tcp = _limit_vector("tcp_offset", self.tcp_offset, 6, MAX_ROTVEC_NORM, "m / rad")
            if not scaled_norm(np.asarray(tcp[:3])) <= 1.0:
                raise ValueError(
                    f"SafetyLimits.tcp_offset translation {tcp[:3]} is longer than 1 m; give "
                    "the TCP in the flange frame in metres."
                )
            put("tcp_offset", tcp)
        n = self.joint_path_samples
        if not (isinstance(n, numbers.Integral) and not isinstance(n, bool) and 2 <= n <= 5000):
            raise ValueError(
                f"SafetyLimits.joint_path_samples must be an integer in [2, 5000], got {n!r}."
            )
        put("joint_path_samples", int(n))
        lo, hi = np.asarray(self.workspace_min), np.asarray(self.workspace_max)
        if not np.all(hi - lo > 2 * self.margin):
            raise ValueError(
                f"SafetyLimits: workspace_min {self.workspace_min} must be below workspace_max "
                f"{self.workspace_max} by more than 2*margin ({2 * self.margin}) on each axis; "
                "fix the box or reduce the margin."
            )
        if not self.table_z + self.min_height_above_table < self.workspace_max[2] - self.margin:
            raise ValueError(
                f"SafetyLimits: table_z + min_height_above_table ({self.table_z} + "
                f"{self.min_height_above_table}) leaves no room below workspace_max z - margin "
                f"({self.workspace_max[2]} - {self.margin}); fix table_z or the box."
            )
        if not np.all(np.asarray(self.joint_min) < np.asarray(self.joint_max)):
            raise ValueError(
                f"SafetyLimits: joint_min {self.joint_min} must be below joint_max "
                f"{self.joint_max} for every joint."
            )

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
        cls,
        workspace,
        *,
        padding: tuple[float, float] = DEFAULT_AROUND_PADDING,
        height: float = 0.45,
        **kwargs,
    ) -> SafetyLimits:
        """The default box over a :class:`~csar_torchrl.envs.heightmap.Workspace`: ``padding``
        ``(x, y)`` wider on each side (room for a home and a bin beside it) and ``height``
        above its table; other limits from ``kwargs``.

        The box is built from the workspace and these explicit numbers only, never from the
        poses it has to check: a home pose or a bin slot outside it is refused by the backend,
        not allowed to widen it. Each padding is at most :data:`MAX_AROUND_PADDING`; a cell
        that needs more passes its own measured ``SafetyLimits(workspace_min=...,
        workspace_max=...)``.

        Examples:
            >>> from csar_torchrl.envs.heightmap import Workspace
            >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
            >>> lim = SafetyLimits.around(ws)
            >>> [round(v, 3) for v in lim.workspace_min], [round(v, 3) for v in lim.workspace_max]
            ([0.126, -0.424, 0.0], [0.774, 0.424, 0.45])
            >>> try:
            ...     SafetyLimits.around(ws, padding=(0.1, 3.0))
            ... except ValueError as err:
            ...     print(str(err).split(";")[0])
            SafetyLimits.around padding must be 2 finite numbers in [0, 0.3] m, got (0.1, 3.0)
        """
        pad = np.asarray(padding, dtype=object)
        ok = pad.shape == (2,) and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool)
            and 0.0 <= float(v) <= MAX_AROUND_PADDING for v in pad
        )
        if not ok:
            raise ValueError(
                f"SafetyLimits.around padding must be 2 finite numbers in [0, "
                f"{MAX_AROUND_PADDING:g}] m, got {padding!r}; a cell whose home or bin lies "
                "farther out passes its own SafetyLimits(workspace_min=..., workspace_max=...)."
            )
        px, py = (float(v) for v in pad)
        (x0, x1), (y0, y1), (z0, _) = workspace.bounds
        return cls(workspace_min=(float(x0 - px), float(y0 - py), float(z0)),
                   workspace_max=(float(x1 + px), float(y1 + py), float(z0 + height)),
                   table_z=float(z0), **kwargs)

    def with_(self, **changes) -> SafetyLimits:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def describe(self) -> dict:
        """The limits as a plain dict (for logs and reports)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


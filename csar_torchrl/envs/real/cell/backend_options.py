"""The hardware backend's options, grouped by what they set: the objects, the pick, the arm's
speeds, the scene reset and the protective-stop recovery.

Each group is a frozen dataclass validated at construction, so a bad value fails before the
robot moves; its fields' ``metadata`` (:mod:`csar_torchrl.schema`) give the recipe validator the
same ranges and choices. :class:`~csar_torchrl.envs.real.cell.hardware_backend.HardwareBackend` and
:class:`~csar_torchrl.envs.real.real_env.RealUR5Env` take them as ``objects=``, ``pick=``,
``motion=``, ``reset=`` and ``recovery=`` (a dict of the fields works too, as a hydra config
gives it).

Examples:
    >>> ResetOptions(mode="operator").mode
    'operator'
    >>> MotionOptions(descent_speed=0.05).descent
    {'speed': 0.05, 'acceleration': 1.2}
    >>> try:
    ...     ResetOptions(mode="magic")
    ... except ValueError as err:
    ...     print(str(err).split(";")[0])
    ResetOptions.mode 'magic' unknown
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TypeVar

from csar_torchrl.schema import option

__all__ = ["CellObjects", "MotionOptions", "PickOptions", "RecoveryOptions", "ResetOptions",
           "REAL_CUBE_SIZE", "RESET_MODES", "as_options"]

#: side of the paper's real cubes (metres): the default object of a real cell
REAL_CUBE_SIZE = 0.065
#: ``"robot"`` puts the objects back itself, ``"operator"`` asks a person, ``"none"`` leaves them
RESET_MODES = ("robot", "operator", "none")

_T = TypeVar("_T")
#: field metadata (:mod:`csar_torchrl.schema`, read by the recipe validator): a number > 0
_POSITIVE = {"range": (0, None), "lo_open": True}


def as_options(cls: type[_T], value: _T | Mapping | None) -> _T:
    """``value`` as a ``cls`` options object: ``None`` gives the defaults, a mapping its fields.

    Examples:
        >>> as_options(PickOptions, {"press_depth": 0.02}).press_depth
        0.02
    """
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls(**value)
    raise TypeError(
        f"expected a {cls.__name__} (or a dict of its fields), got {type(value).__name__}; "
        f"pass {cls.__name__}(...)."
    )


def _positive(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not (isinstance(v, (int, float)) and 0.0 < float(v) < math.inf):
            raise ValueError(f"{owner}.{name} must be a finite number > 0, got {v!r}.")


@dataclass(frozen=True)
class CellObjects:
    """The objects in the cell, as the backend's bookkeeping and bin moves need them.

    Attributes:
        count: objects in the cell (the object count is ``count`` minus those in the bin).
        height: height of the (tallest) objects (metres): bin place / pick / carry heights.
        radius: largest footprint radius (the clearance of a put-down); ``None``: a cube's,
            ``height / sqrt(2)``.
        measure_heights: bin place / pick at the height measured in the heightmap at each pick
            (objects of different heights) instead of ``height``.
    """

    count: int = 10
    height: float = REAL_CUBE_SIZE
    radius: float | None = None
    measure_heights: bool = False

    def __post_init__(self):
        if not int(self.count) >= 1:
            raise ValueError(f"CellObjects.count must be >= 1, got {self.count!r}.")
        _positive("CellObjects", height=self.height)
        if self.radius is not None:
            _positive("CellObjects", radius=self.radius)

    @property
    def footprint_radius(self) -> float:
        """``radius``, or a cube's circumscribed radius when it is not given."""
        return float(self.radius if self.radius is not None else self.height / math.sqrt(2.0))


@dataclass(frozen=True)
class PickOptions:
    """The pick primitive's geometry (metres) and how long the gripper may take to seal.

    Attributes:
        approach_height: above the suction point before the descent.
        press_depth: below the surface the heightmap shows (the cup's bellows take it up).
        lift_height: above the suction point after the grip, before the held check.
        grip_timeout: seconds for the gripper to seal.
    """

    approach_height: float = option(0.10, **_POSITIVE, doc="metres")
    press_depth: float = option(0.012, **_POSITIVE, doc="metres")
    lift_height: float = option(0.15, **_POSITIVE, doc="metres")
    grip_timeout: float = option(1.0, **_POSITIVE, doc="seconds")

    def __post_init__(self):
        _positive("PickOptions", approach_height=self.approach_height,
                  press_depth=self.press_depth, lift_height=self.lift_height,
                  grip_timeout=self.grip_timeout)


@dataclass(frozen=True)
class MotionOptions:
    """Linear move parameters: travel between places, and the slower descent to contact.

    Attributes:
        travel_speed, travel_acceleration: m/s and m/s^2 of every travel move.
        descent_speed: m/s of the moves down to (and the retreat up from) a surface.
    """

    travel_speed: float = option(0.5, **_POSITIVE, doc="m/s of every travel move")
    travel_acceleration: float = option(1.2, **_POSITIVE, doc="m/s^2 of every move")
    descent_speed: float = option(0.1, **_POSITIVE, doc="m/s down to a surface")

    def __post_init__(self):
        _positive("MotionOptions", travel_speed=self.travel_speed,
                  travel_acceleration=self.travel_acceleration,
                  descent_speed=self.descent_speed)

    @property
    def travel(self) -> dict[str, float]:
        """``move_linear`` keywords of a travel move."""
        return dict(speed=float(self.travel_speed), acceleration=float(self.travel_acceleration))

    @property
    def descent(self) -> dict[str, float]:
        """``move_linear`` keywords of a descent."""
        return dict(speed=float(self.descent_speed), acceleration=float(self.travel_acceleration))


@dataclass(frozen=True)
class ResetOptions:
    """How a new episode gets its objects back from the bin.

    Attributes:
        mode: ``"robot"`` (the arm puts each object down at a random free spot), ``"operator"``
            (``operator_prompt`` asks a person and waits) or ``"none"``.
        operator_prompt: ``f(message)`` that returns once a person has reset the scene
            (default ``input``, which always reaches the operator's terminal).
        placement_margin: free gap kept around a put-down object (metres).
        free_spot_samples: random candidates tried before the full scan of the heightmap.
        bin_pick_attempts: bin picks tried per object before it counts as a bin-pick failure
            (a seal can fail once: a leak, dust).
    """

    mode: str = option("robot", choices=RESET_MODES)
    operator_prompt: Callable[[str], object] | None = None
    placement_margin: float = option(0.01, range=(0, None), doc="metres")
    free_spot_samples: int = option(200, range=(1, 100_000))
    bin_pick_attempts: int = option(3, range=(1, 100))

    def __post_init__(self):
        if self.mode not in RESET_MODES:
            raise ValueError(f"ResetOptions.mode {self.mode!r} unknown; use one of {RESET_MODES}.")
        if not (isinstance(self.placement_margin, (int, float)) and self.placement_margin >= 0):
            raise ValueError(f"ResetOptions.placement_margin must be >= 0 metres, got "
                             f"{self.placement_margin!r}.")
        for name in ("free_spot_samples", "bin_pick_attempts"):
            if not int(getattr(self, name)) >= 1:
                raise ValueError(f"ResetOptions.{name} must be >= 1, got "
                                 f"{getattr(self, name)!r}.")

    def prompt(self, message: str) -> None:
        """Ask the operator (``operator_prompt``, or ``input``) and wait for the answer."""
        (self.operator_prompt or input)(message)


@dataclass(frozen=True)
class RecoveryOptions:
    """Protective-stop recovery.

    Attributes:
        max_attempts: unlock attempts before
            :class:`~csar_torchrl.envs.real.interfaces.RobotFaultError`.
        timeout: seconds each unlock may take.
    """

    max_attempts: int = option(3, range=(1, 100))
    timeout: float = option(30.0, **_POSITIVE, doc="seconds")

    def __post_init__(self):
        if int(self.max_attempts) < 1:
            raise ValueError("RecoveryOptions.max_attempts must be >= 1.")
        _positive("RecoveryOptions", timeout=self.timeout)

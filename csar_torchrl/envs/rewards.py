"""The paper's suction rewards, each in one obvious place.

Sim (graded) reward, CSAR paper section III:

    mu  = xy distance from the suction point to the centre of the suctioned object
    r_s = 1 if suction succeeded else 0
    R   = r_s * (2000 if mu <= 5 mm, 1000 if mu <= 10 mm, 100 if mu <= 15 mm, else 1)

The sim backend measures mu to the nearest centre of a flat top of the object
(:func:`csar_torchrl.envs.objects.top_centres`): for cubes, the paper's objects, that is their
centre.

Real (binary) reward: ``R = r_s * 2000`` (a real robot has no ground-truth object centre).

Clearance reward (an option of this library, not the paper's): a sealed pick is paid by the
play its rim leaves on the top it sealed on rather than by its distance to the top's centre,

    c   = distance from the suction point to the edge of the flat top under it - rim radius
    R   = r_s * (2000 if c >= 6 mm, 1000 if c >= 3 mm, 100 if c >= 1 mm, else 1)

so a narrow top (a stepped block's step) is worth less than a wide one even at its centre: a
pick that keeps 3 mm of play under the sim's 10 mm rim still seals a real 13 mm cup
(docs/results.md, "The last real-novel misses, pixel by pixel": it does not move the real
agent).

A reward callable takes ``(success, measure)``. Its ``measure`` attribute names what the
second argument is: ``"distance"`` (the default when absent; ``PickOutcome.distance``) or
``"clearance"`` (``PickOutcome.clearance``); :func:`reward_measure` reads it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

__all__ = ["GradedReward", "BinaryReward", "ClearanceReward", "make_reward", "reward_measure",
           "RewardFn"]

RewardFn = Callable[[bool, "float | None"], float]


def _check_bands(name: str, thresholds: Sequence[float], values: Sequence[float]) -> None:
    if len(thresholds) != len(values):
        raise ValueError(f"{name} needs one value per threshold, got {len(thresholds)} "
                         f"thresholds and {len(values)} values.")


def _first_band(reward: GradedReward | ClearanceReward, within: Callable[[float], bool]) -> float:
    """The value of the first band whose threshold the measure is ``within``, else fallback."""
    for threshold, value in zip(reward.thresholds, reward.values, strict=True):
        if within(threshold):
            return float(value)
    return float(reward.fallback)


@dataclass(frozen=True)
class GradedReward:
    """``r_s * value_k`` for the first threshold ``mu <= thresholds[k]``, else ``fallback``.

    Args:
        thresholds: increasing distances (metres), default 5/10/15 mm.
        values: reward for each threshold band, default 2000/1000/100.
        fallback: reward of a success farther than the last threshold, default 1.

    Examples:
        >>> r = GradedReward()
        >>> r(True, 0.004), r(True, 0.012), r(True, 0.05), r(False, 0.0)
        (2000.0, 100.0, 1.0, 0.0)
    """

    thresholds: Sequence[float] = (0.005, 0.010, 0.015)
    values: Sequence[float] = (2000.0, 1000.0, 100.0)
    fallback: float = 1.0
    measure: ClassVar[str] = "distance"

    def __post_init__(self) -> None:
        _check_bands("GradedReward", self.thresholds, self.values)
        if list(self.thresholds) != sorted(self.thresholds):
            raise ValueError(f"GradedReward thresholds must increase, got {self.thresholds}.")

    def __call__(self, success: bool, distance: float | None) -> float:
        if not success:
            return 0.0
        if distance is None:
            raise ValueError(
                "The graded reward needs the distance to the object centre, but the backend "
                "reported none (a real robot cannot measure it); use reward='binary'."
            )
        return _first_band(self, lambda threshold: distance <= threshold)


@dataclass(frozen=True)
class BinaryReward:
    """``r_s * value`` (default 2000).

    Examples:
        >>> BinaryReward()(True, None), BinaryReward()(False, None)
        (2000.0, 0.0)
    """

    value: float = 2000.0
    measure: ClassVar[str] = "distance"

    def __call__(self, success: bool, distance: float | None = None) -> float:
        return float(self.value) if success else 0.0


@dataclass(frozen=True)
class ClearanceReward:
    """``r_s * value_k`` for the first threshold ``clearance >= thresholds[k]``, else
    ``fallback``; the clearance is the play the rim leaves to the edge of the top it sealed on.

    Args:
        thresholds: decreasing clearances (metres), default 6/3/1 mm.
        values: reward for each threshold band, default 2000/1000/100.
        fallback: reward of a success with less clearance than the last threshold, default 1.

    Examples:
        >>> r = ClearanceReward()
        >>> r(True, 0.008), r(True, 0.004), r(True, 0.0005), r(False, None)
        (2000.0, 1000.0, 1.0, 0.0)
        >>> r.measure
        'clearance'
    """

    thresholds: Sequence[float] = (0.006, 0.003, 0.001)
    values: Sequence[float] = (2000.0, 1000.0, 100.0)
    fallback: float = 1.0
    measure: ClassVar[str] = "clearance"

    def __post_init__(self) -> None:
        _check_bands("ClearanceReward", self.thresholds, self.values)
        if list(self.thresholds) != sorted(self.thresholds, reverse=True):
            raise ValueError(
                f"ClearanceReward thresholds must decrease (the widest play first), got "
                f"{self.thresholds}.")

    def __call__(self, success: bool, clearance: float | None) -> float:
        if not success:
            return 0.0
        if clearance is None:
            raise ValueError(
                "The clearance reward needs the play between the cup's rim and the edge of the "
                "top it sealed on, but the backend reported none (only a simulator knows it); "
                "use reward='binary' on a real robot.")
        return _first_band(self, lambda threshold: clearance >= threshold)


def reward_measure(reward_fn: RewardFn) -> str:
    """What the second argument of ``reward_fn`` is: ``"distance"`` or ``"clearance"``.

    Examples:
        >>> reward_measure(GradedReward()), reward_measure(ClearanceReward())
        ('distance', 'clearance')
        >>> reward_measure(lambda success, distance: float(success))
        'distance'
    """
    measure = getattr(reward_fn, "measure", "distance")
    if measure not in ("distance", "clearance"):
        raise ValueError(
            f"A reward's measure must be 'distance' or 'clearance', got {measure!r} from "
            f"{reward_fn!r}.")
    return measure


def make_reward(reward: str | RewardFn) -> RewardFn:
    """``"graded"`` | ``"binary"`` | ``"clearance"`` | any callable ``(success, measure) ->
    float`` (see the module doc)."""
    if callable(reward):
        return reward
    if reward == "graded":
        return GradedReward()
    if reward == "binary":
        return BinaryReward()
    if reward == "clearance":
        return ClearanceReward()
    raise ValueError(
        f"Unknown reward {reward!r}; use 'graded', 'binary', 'clearance', or a callable "
        "(success: bool, distance: float | None) -> float."
    )

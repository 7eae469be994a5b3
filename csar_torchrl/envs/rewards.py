"""The paper's suction rewards, each in one obvious place.

Sim (graded) reward, CSAR paper section III:

    mu  = xy distance from the suction point to the centre of the suctioned object
    r_s = 1 if suction succeeded else 0
    R   = r_s * (2000 if mu <= 5 mm, 1000 if mu <= 10 mm, 100 if mu <= 15 mm, else 1)

The sim backend measures mu to the nearest centre of a flat top of the object
(:func:`csar_torchrl.envs.objects.top_centres`): for cubes, the paper's objects, that is their
centre.

Real (binary) reward: ``R = r_s * 2000`` (a real robot has no ground-truth object centre).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

__all__ = ["GradedReward", "BinaryReward", "make_reward", "RewardFn"]

RewardFn = Callable[[bool, "float | None"], float]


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

    def __post_init__(self) -> None:
        if len(self.thresholds) != len(self.values):
            raise ValueError(
                f"GradedReward needs one value per threshold, got {len(self.thresholds)} "
                f"thresholds and {len(self.values)} values."
            )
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
        for threshold, value in zip(self.thresholds, self.values, strict=True):
            if distance <= threshold:
                return float(value)
        return float(self.fallback)


@dataclass(frozen=True)
class BinaryReward:
    """``r_s * value`` (default 2000).

    Examples:
        >>> BinaryReward()(True, None), BinaryReward()(False, None)
        (2000.0, 0.0)
    """

    value: float = 2000.0

    def __call__(self, success: bool, distance: float | None = None) -> float:
        return float(self.value) if success else 0.0


def make_reward(reward: str | RewardFn) -> RewardFn:
    """``"graded"`` | ``"binary"`` | any callable ``(success, distance) -> float``."""
    if callable(reward):
        return reward
    if reward == "graded":
        return GradedReward()
    if reward == "binary":
        return BinaryReward()
    raise ValueError(
        f"Unknown reward {reward!r}; use 'graded', 'binary', or a callable "
        "(success: bool, distance: float | None) -> float."
    )

"""Suction success metrics: windowed success rate per agent and steps-to-threshold.

The paper (Liu et al., ICRA 2023, Fig. 4-6) reports the *suction success rate* of the real robot
against training step and how many real steps CSAR needs before it reaches 80 %. Here:

* windowed success at step ``t`` = mean of the last ``window`` suction outcomes (fewer at the
  start of a run);
* steps-to-threshold = the first step ``t`` (1-based: the number of attempts made so far) at which
  at least ``min_count`` attempts were made and the windowed success is ``>= threshold``;
* of a frozen evaluation's history (``[{"step", "cells": {cell: {"success"}}}]``): the first
  evaluated step at the threshold and the normalised area under the curve.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "SuccessTracker",
    "frozen_curve_auc",
    "perfect_policy_band",
    "steps_to_frozen_threshold",
    "steps_to_threshold",
    "windowed_success",
]


def perfect_policy_band(
    *,
    total_steps: int,
    window: int,
    eps_init: float,
    eps_end: float,
    annealing_num_steps: int,
    random_success: float = 0.05,
    quantiles: tuple[float, float] = (0.1, 0.9),
    num_runs: int = 1000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The windowed online success a perfect policy shows under epsilon-greedy exploration.

    The null of an online learning curve: a policy whose greedy pick always succeeds, exploring
    with ``eps(t) = max(eps_end, eps_init - t (eps_init - eps_end) / annealing_num_steps)``
    (TorchRL's ``EGreedyModule`` schedule) where a random pick succeeds with probability
    ``random_success``, simulated ``num_runs`` times and windowed like the runs. A windowed
    curve inside this band says nothing about learning: the schedule alone puts it there.

    Returns:
        ``(low, median, high)`` over the runs at each step, ``low``/``high`` the ``quantiles``.

    Examples:
        >>> lo, med, hi = perfect_policy_band(total_steps=100, window=20, eps_init=0.5,
        ...                                   eps_end=0.1, annealing_num_steps=100)
        >>> bool(med[10] < 0.8 <= med[-1]), bool((lo <= med).all() and (med <= hi).all())
        (True, True)
    """
    t = np.arange(int(total_steps))
    slope = (float(eps_init) - float(eps_end)) / max(int(annealing_num_steps), 1)
    eps = np.maximum(float(eps_end), float(eps_init) - t * slope)
    p = (1.0 - eps) + eps * float(random_success)
    rng = np.random.default_rng(seed)
    hits = rng.random((int(num_runs), t.size)) < p
    c = np.concatenate([np.zeros((hits.shape[0], 1)), np.cumsum(hits, axis=1)], axis=1)
    idx = np.arange(1, t.size + 1)
    lo_idx = np.maximum(idx - int(window), 0)
    curves = (c[:, idx] - c[:, lo_idx]) / (idx - lo_idx)
    q = np.quantile(curves, [quantiles[0], 0.5, quantiles[1]], axis=0)
    return q[0], q[1], q[2]


def windowed_success(successes: Iterable[bool | float], window: int) -> np.ndarray:
    """Running success rate over the last ``window`` attempts.

    Args:
        successes: suction outcomes, one per step (bool or 0/1).
        window: number of most recent attempts averaged.

    Returns:
        float64 array, same length as ``successes``; entry ``t`` averages attempts
        ``max(0, t - window + 1) .. t``.

    Examples:
        >>> windowed_success([1, 0, 1, 1], window=2).tolist()
        [1.0, 0.5, 0.5, 1.0]
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}; pass a positive number of steps.")
    x = np.asarray(list(successes), dtype=np.float64)
    if x.size == 0:
        return x
    c = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(1, x.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def steps_to_threshold(
    successes: Iterable[bool | float],
    *,
    threshold: float = 0.8,
    window: int = 20,
    min_count: int | None = None,
) -> int | None:
    """First step (1-based) whose windowed success reaches ``threshold``; ``None`` if never.

    Args:
        successes: suction outcomes, one per step.

    Keyword Args:
        threshold: success rate to reach (the paper: 0.8).
        window: window of the running success rate.
        min_count: attempts required before a step can count (default ``window``), so that two
            lucky first attempts do not count as "80 % reached".

    Examples:
        >>> steps_to_threshold([0, 1, 1, 1, 1], threshold=0.8, window=4)
        5
    """
    min_count = window if min_count is None else min_count
    rate = windowed_success(successes, window)
    ok = np.nonzero(rate[min_count - 1 :] >= threshold - 1e-12)[0] if rate.size >= min_count else []
    return int(ok[0]) + min_count if len(ok) else None


class SuccessTracker:
    """Windowed suction success per agent (named robots: ``"sim0"``, ``"real"``, ...).

    Args:
        names: the tracked robots.

    Keyword Args:
        window: window of the running success rate (default 20 steps).
        threshold: the steps-to-threshold level (default 0.8).

    Examples:
        >>> tr = SuccessTracker(["sim0", "real"], window=2)
        >>> tr.update("real", True); tr.update("real", False)
        >>> tr.rate("real"), tr.steps("real")
        (0.5, 2)
    """

    def __init__(self, names: Sequence[str], *, window: int = 20, threshold: float = 0.8) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}.")
        self.names = list(names)
        self.window = int(window)
        self.threshold = float(threshold)
        self.history: dict[str, list[bool]] = {n: [] for n in self.names}

    def update(self, name: str, success: bool) -> None:
        """Record one suction outcome of ``name``."""
        if name not in self.history:
            raise ValueError(f"unknown agent {name!r}; tracked agents are {self.names}.")
        self.history[name].append(bool(success))

    def steps(self, name: str) -> int:
        """Number of attempts recorded for ``name``."""
        return len(self.history[name])

    def rate(self, name: str) -> float:
        """Current windowed success of ``name`` (0.0 before the first attempt)."""
        h = self.history[name][-self.window :]
        return float(np.mean(h)) if h else 0.0

    def curve(self, name: str) -> np.ndarray:
        """Windowed success of ``name`` at every step."""
        return windowed_success(self.history[name], self.window)

    def steps_to_threshold(self, name: str, threshold: float | None = None) -> int | None:
        """First step at which ``name`` reached ``threshold`` (default ``self.threshold``)."""
        thr = self.threshold if threshold is None else threshold
        return steps_to_threshold(self.history[name], threshold=thr, window=self.window)

    def mean_rate(self, names: Iterable[str]) -> float:
        """Mean of the windowed success of several agents (e.g. all sim agents)."""
        names = list(names)
        return float(np.mean([self.rate(n) for n in names])) if names else 0.0

    def state_dict(self) -> dict:
        return {
            "window": self.window,
            "threshold": self.threshold,
            "history": {n: list(h) for n, h in self.history.items()},
        }

    def load_state_dict(self, state: dict) -> None:
        if set(state["history"]) != set(self.history):
            raise ValueError(
                f"checkpoint tracks agents {sorted(state['history'])}, this run "
                f"{sorted(self.history)}; resume with the same strategy and number of agents."
            )
        self.window = int(state["window"])
        self.threshold = float(state["threshold"])
        self.history = {n: [bool(v) for v in h] for n, h in state["history"].items()}


def steps_to_frozen_threshold(history: Sequence[Mapping[str, Any]], cell: str, *,
                              threshold: float = 0.8) -> int | None:
    """First evaluated step whose frozen success on ``cell`` reaches ``threshold``.

    Examples:
        >>> h = [{"step": 50, "cells": {"real/cubes": {"success": 0.6}}},
        ...      {"step": 100, "cells": {"real/cubes": {"success": 0.85}}}]
        >>> steps_to_frozen_threshold(h, "real/cubes")
        100
    """
    for entry in history:
        s = entry["cells"].get(cell)
        if s is not None and s["success"] >= threshold - 1e-12:
            return int(entry["step"])
    return None


def frozen_curve_auc(history: Sequence[Mapping[str, Any]], cell: str, *,
                     last_step: int) -> float | None:
    """Normalised area under the frozen success curve of ``cell`` over ``[0, last_step]``.

    The trapezoid rule over the evaluated steps, divided by ``last_step``: 1.0 is a policy
    that succeeds always from step 0 on. ``None`` unless the curve starts at step 0 and ends at
    ``last_step`` (an area over part of the run would not compare across runs).

    Examples:
        >>> h = [{"step": s, "cells": {"c": {"success": v}}} for s, v in [(0, 0.0), (10, 1.0)]]
        >>> frozen_curve_auc(h, "c", last_step=10)
        0.5
    """
    pts = sorted((int(e["step"]), float(e["cells"][cell]["success"]))
                 for e in history if cell in e["cells"])
    if not pts or pts[0][0] != 0 or pts[-1][0] != int(last_step) or last_step <= 0:
        return None
    steps, rates = zip(*pts, strict=True)
    return float(np.trapezoid(rates, steps) / last_step)

"""Paired comparisons of two study arms over the same seeds: effect, 95 % CI and an exact p.

Two arms of a study run with the same seeds (the same pre-training, scenes and noise streams
per seed), so the per-seed differences ``d_i = b_i - a_i`` carry the comparison. Reported:

* the mean difference and a 95 % t interval ``mean +- t_{0.975, n-1} * sd / sqrt(n)``;
* an **exact** two-sided sign-flip permutation p-value: under the null the sign of each ``d_i``
  is a fair coin, so ``p = #{s in {-1, +1}^n : |mean(s * d)| >= |mean(d)|} / 2^n`` over all
  ``2^n`` sign patterns (exact for ``n <= MAX_EXACT_SEEDS``). The smallest p it can give is
  ``2 / 2^n``: 0.0625 at 5 seeds, 0.002 at 10 — so a study that claims p < 0.05 needs >= 6
  paired seeds, and one that reports fewer says "cannot tell".

:func:`paired_contrasts` applies it to a study's variants (run summaries grouped by variant, as
:func:`~csar_torchrl.experiments.studies.study_report` groups them): each against a reference,
paired by seed, on the frozen metrics of :data:`CONTRAST_METRICS`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["CONTRAST_METRICS", "MAX_EXACT_SEEDS", "min_sign_flip_p", "paired_contrast",
           "paired_contrasts", "sign_flip_p", "t975", "variant_named"]

#: 2^20 sign patterns (~1 M) are enumerated in well under a second
MAX_EXACT_SEEDS = 20

#: Student's t 0.975 quantiles for 1-30 degrees of freedom (the standard table)
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    """Student's t 0.975 quantile (a two-sided 95 % interval's multiplier).

    The table up to 30 degrees of freedom, then the Cornish-Fisher expansion around the normal
    quantile (within 1e-3 there).

    Examples:
        >>> t975(9), round(t975(120), 3)
        (2.262, 1.98)
    """
    if df < 1:
        raise ValueError(f"a t interval needs >= 1 degree of freedom, got {df}.")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def min_sign_flip_p(n: int) -> float:
    """The smallest two-sided p an exact sign-flip test over ``n`` pairs can reach.

    Examples:
        >>> min_sign_flip_p(5), min_sign_flip_p(10)
        (0.0625, 0.001953125)
    """
    return 2.0 / 2 ** int(n) if n > 0 else 1.0


def sign_flip_p(diffs: Sequence[float]) -> float:
    """Exact two-sided sign-flip permutation p-value of the mean of ``diffs``.

    Examples:
        >>> sign_flip_p([1.0] * 10)
        0.001953125
        >>> sign_flip_p([1.0, -1.0])
        1.0
    """
    d = np.asarray(diffs, dtype=float)
    n = d.size
    if n == 0:
        return 1.0
    if n > MAX_EXACT_SEEDS:
        raise ValueError(f"an exact sign-flip test over {n} pairs enumerates 2^{n} patterns; "
                         f"use at most {MAX_EXACT_SEEDS} pairs.")
    observed = abs(d.mean())
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=n)))
    means = np.abs(signs @ d) / n
    return float(np.mean(means >= observed - 1e-12))


def paired_contrast(a: Sequence[float | None], b: Sequence[float | None]) -> dict[str, Any]:
    """The paired difference ``b - a`` over the seeds both arms have a value for.

    Args:
        a: the reference arm's per-seed values, in seed order.
        b: the other arm's, in the same seed order (``None``: missing, that pair is dropped).

    Returns:
        ``n``, ``mean_a``, ``mean_b``, ``diff_mean``, ``ci95`` (t interval, ``None`` below 2
        pairs), ``p_sign_flip`` (exact), ``min_p`` (the smallest p ``n`` pairs allow),
        ``signs`` (how many differences are > 0, = 0, < 0) and ``diffs``.

    Examples:
        >>> c = paired_contrast([0.5, 0.6, 0.4, 0.5], [0.7, 0.8, 0.5, 0.9])
        >>> c["n"], round(c["diff_mean"], 3), c["p_sign_flip"], c["signs"]
        (4, 0.225, 0.125, {'>0': 4, '=0': 0, '<0': 0})
    """
    if len(a) != len(b):
        raise ValueError(f"paired arms need one value per seed each, got {len(a)} and {len(b)}.")
    pairs = [(float(x), float(y)) for x, y in zip(a, b, strict=True)
             if x is not None and y is not None and math.isfinite(x) and math.isfinite(y)]
    n = len(pairs)
    if n == 0:
        return {"n": 0, "mean_a": None, "mean_b": None, "diff_mean": None, "ci95": None,
                "p_sign_flip": None, "min_p": 1.0, "signs": {">0": 0, "=0": 0, "<0": 0},
                "diffs": []}
    xa, xb = (np.array(v) for v in zip(*pairs, strict=True))
    d = xb - xa
    ci = None
    if n >= 2:
        half = t975(n - 1) * d.std(ddof=1) / math.sqrt(n)
        ci = [float(d.mean() - half), float(d.mean() + half)]
    return {"n": n, "mean_a": float(xa.mean()), "mean_b": float(xb.mean()),
            "diff_mean": float(d.mean()), "ci95": ci, "p_sign_flip": sign_flip_p(d),
            "min_p": min_sign_flip_p(n),
            "signs": {">0": int((d > 0).sum()), "=0": int((d == 0).sum()),
                      "<0": int((d < 0).sum())},
            "diffs": d.tolist()}


#: the per-seed quantities a contrast compares: name -> f(run summary with "frozen", cell)
CONTRAST_METRICS = ("frozen_steps_to_threshold", "frozen_auc", "frozen_final_success")


def _contrast_value(summary: Mapping[str, Any], metric: str, cell: str) -> float | None:
    fz = summary.get("frozen") or {}
    if metric == "frozen_steps_to_threshold":  # censored at the run length: never -> T
        if cell not in fz.get("final_success", {}):
            return None
        hit = fz["steps_to_threshold"].get(cell)
        return float(summary["steps"] if hit is None else hit)
    if metric == "frozen_auc":
        v = fz.get("auc", {}).get(cell)
        return None if v is None else float(v)
    v = fz.get("final_success", {}).get(cell)
    return None if v is None else float(v)


def variant_named(name: str | None, variants: Mapping[str, Sequence[str]]) -> str | None:
    """The variant label ``name`` means: a label, a swept ``key=value`` or a bare value."""
    if name is None or name in variants:
        return name
    hits = [label for label, values in variants.items()
            if name in values or name in [v.split("=", 1)[-1] for v in values]]
    if len(hits) == 1:
        return hits[0]
    raise ValueError(f"contrast reference {name!r} names {len(hits)} variants of the study; "
                     f"give one of {list(variants)} (or its key=value).")


def paired_contrasts(grouped: Mapping[str, Sequence[Mapping[str, Any]]], *,
                     reference: str | None = None,
                     cells: Mapping[str, str] | None = None) -> list[dict[str, Any]]:
    """Every variant against ``reference`` (default: the first), paired by seed.

    For each metric of :data:`CONTRAST_METRICS` on its cell (``cells``: metric -> cell;
    default ``real/cubes`` for steps and AUC, ``real/novel`` for final success), the paired
    difference variant - reference over the seeds both have
    (:func:`paired_contrast`: mean, 95 % t CI, exact
    sign-flip p). Steps to the threshold count a seed that never reaches it as the run length.
    """
    cells = {"frozen_steps_to_threshold": "real/cubes", "frozen_auc": "real/cubes",
             "frozen_final_success": "real/novel", **dict(cells or {})}
    labels = list(grouped)
    if not labels:
        return []
    reference = labels[0] if reference is None else reference
    if reference not in grouped:
        raise ValueError(f"contrast reference {reference!r} is not a variant of the study "
                         f"({labels}).")
    by_seed = {label: {s["seed"]: s for s in ss} for label, ss in grouped.items()}
    out = []
    for label in labels:
        if label == reference:
            continue
        seeds = sorted(set(by_seed[reference]) & set(by_seed[label]), key=str)
        row: dict[str, Any] = {"reference": reference, "variant": label, "seeds": seeds}
        for metric in CONTRAST_METRICS:
            cell = cells[metric]
            a = [_contrast_value(by_seed[reference][k], metric, cell) for k in seeds]
            b = [_contrast_value(by_seed[label][k], metric, cell) for k in seeds]
            row[metric] = {"cell": cell, **paired_contrast(a, b)}
        out.append(row)
    return out

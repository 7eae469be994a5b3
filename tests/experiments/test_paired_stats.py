"""Paired contrasts: the exact sign-flip test against brute force, the t interval, the floor."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from csar_torchrl.experiments.paired_stats import (
    min_sign_flip_p,
    paired_contrast,
    sign_flip_p,
    t975,
)


def _brute_force_p(d):
    obs = abs(sum(d)) / len(d)
    hits = sum(abs(sum(s * x for s, x in zip(signs, d, strict=True))) / len(d) >= obs - 1e-12
               for signs in itertools.product((-1, 1), repeat=len(d)))
    return hits / 2 ** len(d)


@pytest.mark.parametrize("seed", range(5))
def test_sign_flip_p_is_the_exact_permutation_p(seed):
    d = np.random.default_rng(seed).normal(0.3, 1.0, size=8).round(2)
    assert sign_flip_p(d) == pytest.approx(_brute_force_p(list(d)))


def test_the_smallest_p_is_two_over_two_to_the_n():
    assert sign_flip_p([0.1] * 5) == min_sign_flip_p(5) == 0.0625
    assert sign_flip_p([0.1] * 10) == pytest.approx(0.002, abs=1e-4)
    with pytest.raises(ValueError, match="at most 20"):
        sign_flip_p([1.0] * 21)


def test_t_interval_matches_the_table_and_drops_missing_pairs():
    a = [0.5, 0.6, None, 0.4, 0.5, float("nan")]
    b = [0.7, 0.8, 0.9, 0.5, 0.9, 0.2]
    c = paired_contrast(a, b)
    d = np.array([0.2, 0.2, 0.1, 0.4])
    half = 3.182 * d.std(ddof=1) / 2
    assert c["n"] == 4 and c["diff_mean"] == pytest.approx(d.mean())
    assert c["ci95"] == pytest.approx([d.mean() - half, d.mean() + half])
    assert c["signs"] == {">0": 4, "=0": 0, "<0": 0} and c["min_p"] == 0.125
    assert paired_contrast([None], [1.0])["n"] == 0
    with pytest.raises(ValueError, match="one value per seed"):
        paired_contrast([1.0], [1.0, 2.0])


def test_t975_is_continuous_past_the_table():
    assert t975(30) == pytest.approx(2.042)
    assert t975(31) == pytest.approx(2.040, abs=2e-3)
    assert t975(1000) == pytest.approx(1.962, abs=1e-3)
    assert t975(5) == 2.571

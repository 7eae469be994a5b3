"""Object specs that need no simulator: porous objects (``porous_fraction``)."""

from __future__ import annotations

import colorsys
import math

import numpy as np
import pytest

from csar_torchrl.envs.objects import make_object_specs


def _shapes(specs):
    return [(s.name, s.parts, s.height, s.footprint_radius) for s in specs]


@pytest.mark.parametrize("object_set", ["cubes", "mixed", "novel"])
def test_porous_fraction_keeps_the_scene_and_marks_a_share_of_it(object_set):
    plain = make_object_specs(object_set, 10, np.random.default_rng(7))
    # fraction 0 draws nothing more: the scenes of every existing run stay what they were
    assert make_object_specs(object_set, 10, np.random.default_rng(7), porous_fraction=0.0) == plain
    assert not any(s.porous for s in plain)
    for fraction, expected in ((0.3, 3), (0.01, 1), (0.5, 5), (0.95, 9)):
        specs = make_object_specs(object_set, 10, np.random.default_rng(7),
                                  porous_fraction=fraction)
        assert _shapes(specs) == _shapes(plain)  # the same shapes, only the material differs
        assert sum(s.porous for s in specs) == expected
        for spec, base in zip(specs, plain, strict=True):
            if not spec.porous:
                assert spec == base


def test_porous_objects_are_pale_and_the_others_saturated():
    """The material is visible in colour: HSV from the standard library, not from the code
    that drew the colours."""
    sats = {True: [], False: []}
    for seed in range(20):
        for spec in make_object_specs("mixed", 10, np.random.default_rng(seed),
                                      porous_fraction=0.4):
            h, s, v = colorsys.rgb_to_hsv(*spec.color[:3])
            sats[spec.porous].append(s)
            if spec.porous:
                assert v >= 0.8 - 1e-9
    assert max(sats[True]) <= 0.3 + 1e-9 and min(sats[False]) >= 0.6 - 1e-9
    assert len(sats[True]) == 80 and len(sats[False]) == 120


@pytest.mark.parametrize("fraction", [1.0, -0.1, math.nan, math.inf, 3])
def test_bad_porous_fraction_is_refused(fraction):
    with pytest.raises(ValueError, match=r"porous_fraction must be in \[0, 1\)"):
        make_object_specs("cubes", 5, np.random.default_rng(0), porous_fraction=fraction)


def test_a_single_object_cannot_be_porous():
    with pytest.raises(ValueError, match="num_objects >= 2"):
        make_object_specs("cubes", 1, np.random.default_rng(0), porous_fraction=0.5)
    specs = make_object_specs("cubes", 2, np.random.default_rng(0), porous_fraction=0.9)
    assert [s.porous for s in specs].count(True) == 1  # never all: one still seals

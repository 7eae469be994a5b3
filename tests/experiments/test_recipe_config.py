"""compose_recipe_config: the config a recipe run gets, from hydra's own compose API."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import HydraException
from omegaconf import OmegaConf

from csar_torchrl.experiments.recipe_config import compose_recipe_config

REPO = Path(__file__).resolve().parents[2]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"
PARTS = REPO / "benchmarks" / "results" / "frozen_eval_parts"


def _as_hydra(overrides):
    """A committed part's ``--override [+]K=V`` as the hydra override ``++K=V`` (add or
    replace), as docs/results.md ("How they were measured") writes them."""
    return ["++" + o.lstrip("+") for o in overrides]


def _recipe_job_config(monkeypatch, capsys, overrides):
    """The job config ``python recipes/csar.py <overrides>`` runs with (hydra's ``--cfg job``:
    the recipe's own ``@hydra.main`` composes and prints it; run as ``__main__`` in this
    process)."""
    spec = importlib.util.spec_from_file_location("__main__", REPO / "recipes" / "csar.py")
    monkeypatch.setattr(sys, "argv", ["csar.py", *overrides, "--cfg", "job"])
    capsys.readouterr()
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
    return OmegaConf.create(capsys.readouterr().out)


@pytest.mark.parametrize("overrides", [
    ["preset=lite_paper"],
    ["preset=paper"],  # includes lite_paper through its defaults list
    ["preset=reference", "strategy=sim_to_real", "++real_agent.explore_local_fraction=0.0"],
    ["preset=smoke", "num_sim=5", "+foo=1", "~env.sim.object_set"],
])
def test_the_composed_config_is_the_one_the_recipe_runs_with(monkeypatch, capsys, overrides):
    ours = compose_recipe_config(CSAR_CONFIG, overrides)
    theirs = _recipe_job_config(monkeypatch, capsys, overrides)
    assert OmegaConf.to_container(ours) == OmegaConf.to_container(theirs)
    assert OmegaConf.is_struct(ours) and "hydra" not in ours and "defaults" not in ours


def test_a_preset_includes_another_through_its_defaults_list():
    paper = compose_recipe_config(CSAR_CONFIG, ["preset=paper"])
    lite = compose_recipe_config(CSAR_CONFIG, ["preset=lite_paper"])
    assert paper.net.variant == "paper" and paper.net.heightmap_size == 224
    for key in ("env.sim.object_set", "env.real.porous_fraction", "pretrain.level_measure",
                "frozen_eval.every", "frozen_eval.final_object_sets"):
        assert OmegaConf.select(paper, key) == OmegaConf.select(lite, key), key


def test_hydra_rejects_what_the_recipe_would_reject():
    with pytest.raises(HydraException):
        compose_recipe_config(CSAR_CONFIG, ["preset=nope"])
    with pytest.raises(HydraException):
        compose_recipe_config(CSAR_CONFIG, ["no_such_key=1"])  # a new key needs +


def test_composing_inside_another_recipes_hydra_keeps_that_hydra():
    with initialize_config_dir(str(REPO / "recipes" / "config" / "evaluate_policy"),
                               version_base=None):
        outer = GlobalHydra.instance().hydra
        cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke"])
        assert cfg.net.heightmap_size == 32
        assert GlobalHydra.instance().hydra is outer
        assert "csar_preset" in compose("config")  # the outer app composes its own again
    assert not GlobalHydra.instance().is_initialized()


def test_the_reference_preset_is_the_studies_reference_config():
    """Every study of docs/results.md below its first section trained on ``preset=reference``
    plus its own overrides; the recipe's default is the reference plus local_0.5_sims_hard's."""
    ref = compose_recipe_config(CSAR_CONFIG, ["preset=reference"])
    assert ref.agent.explore_local_fraction == 0.0 and ref.env.sim.object_set == "mixed"
    # the real agent and the pre-training have nothing of their own: they follow the overrides
    moved = compose_recipe_config(CSAR_CONFIG, ["preset=reference",
                                                "agent.explore_local_fraction=1.0",
                                                "env.sim.object_set=cubes"])
    assert moved.real_agent.explore_local_fraction == 1.0
    assert moved.pretrain.env_sim.object_set == "cubes"
    part = json.loads((PARTS / "train-seed0-local_0.5_sims_hard.json").read_text())
    as_measured = compose_recipe_config(CSAR_CONFIG, ["preset=reference", *_as_hydra(
        part["overrides"])])
    default = compose_recipe_config(CSAR_CONFIG, [])
    plain = [OmegaConf.to_container(c, resolve=True) for c in (as_measured, default)]
    for c in plain:
        c.pop("frozen_eval")  # the studies' frozen evaluation (every 135 steps, real cubes)
    assert plain[0] == plain[1]


def test_every_committed_parts_overrides_compose_on_its_base():
    seen = set()
    for path in sorted(PARTS.glob("*.json")):
        part = json.loads(path.read_text())
        key = (part.get("base", "reference"), tuple(part.get("overrides", ())))
        if key in seen:
            continue
        seen.add(key)
        base = [] if key[0] == "recipe" else ["preset=reference"]
        cfg = compose_recipe_config(CSAR_CONFIG, [*base, *_as_hydra(key[1])])
        for o in key[1]:  # each override landed
            k, v = o.lstrip("+").split("=", 1)
            assert OmegaConf.select(cfg, k) is not None or v == "null", (path.name, o)
    assert len(seen) > 40

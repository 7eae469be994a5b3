"""Every CSAR recipe's config composes with both presets; a study recipe runs end to end."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

REPO = Path(__file__).resolve().parents[2]
RECIPES = ["csar", "sim_to_real", "ablate_num_sim", "ablate_pretrain", "ablate_topology",
           "novel_objects"]


@pytest.mark.parametrize("recipe", RECIPES)
@pytest.mark.parametrize("preset", ["default", "smoke"])
def test_recipe_config_composes(recipe, preset):
    first = (REPO / "recipes" / "config" / recipe / "preset" / f"{preset}.yaml").read_text()
    assert first.startswith("# @package _global_")
    with initialize_config_dir(str(REPO / "recipes" / "config" / recipe), version_base=None):
        cfg = compose("config", overrides=[f"preset={preset}"])
    assert (REPO / "recipes" / f"{recipe}.py").is_file()
    if recipe == "csar":
        assert cfg.num_sim == (3 if preset == "default" else 2)
        assert cfg.consensus.topology == "star" and cfg.consensus.order == "cta"
    else:
        assert cfg.csar_preset == preset and list(cfg.seeds) == ([0, 1, 2] if preset == "default"
                                                                 else [0])


def test_ablate_topology_smoke_subprocess(tmp_path):
    standin = "tests.training.standin_env.StandInSuctionEnv"
    over = (f"csar_overrides=['env.sim._target_={standin}','+env.sim.cube_px=10',"
            f"'env.real._target_={standin}','+env.real.cube_px=10',"
            f"'pretrain.cache_dir={tmp_path / 'pre'}','runs_root={tmp_path}']")
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run([sys.executable, str(REPO / "recipes" / "ablate_topology.py"),
                          "preset=smoke", f"out_dir={tmp_path}", over, "orders=[cta,atc]"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "star CTA" in out.stdout and "ring ATC" in out.stdout
    for ext in ("json", "csv", "png"):
        assert (tmp_path / f"csar_topology.{ext}").is_file()

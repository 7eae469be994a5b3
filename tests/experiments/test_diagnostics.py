"""The diagnostics of recipes/diagnose.py on the smoke cells (32x32, a few scenes)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from csar_torchrl.experiments import diagnostics
from csar_torchrl.experiments.frozen_eval import make_eval_env
from csar_torchrl.experiments.recipe_config import compose_recipe_config
from csar_torchrl.modules import DepthHeuristicPolicy
from tests._launch import child_env

REPO = Path(__file__).resolve().parents[2]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"


def _smoke():
    return compose_recipe_config(CSAR_CONFIG, ["preset=smoke"])


def test_the_pooled_heuristic_is_the_heuristic_seen_through_a_coarser_q_map():
    env = make_eval_env(_smoke(), "sim", "cubes")
    try:
        td = env.reset()
    finally:
        env.close()
    plain = DepthHeuristicPolicy()(td.clone())
    assert int(diagnostics.PooledHeuristic(stride=1)(td.clone())["action"]) == \
        int(plain["action"])
    pooled = diagnostics.PooledHeuristic(stride=2)(td.clone())
    size = tuple(td["depth_heightmap"].shape[-2:])
    coarse = F.avg_pool2d(plain["action_value"].reshape(1, 1, *size).float(), 2)
    expected = F.interpolate(coarse, size=size, mode="bilinear", align_corners=False)
    assert torch.allclose(pooled["action_value"], expected.reshape(pooled["action_value"].shape))
    assert int(pooled["action"]) == int(pooled["action_value"].argmax())


def test_failure_diagnosis_splits_the_failures_of_a_runs_real_agent(tmp_path):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from csar_torchrl.training import PixelDQNAgent, save_checkpoint

    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "strategy=sim_to_real"])
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    env = make_eval_env(cfg, "real", "cubes")
    torch.manual_seed(0)
    agent = PixelDQNAgent(instantiate(cfg.net), action_spec=env.action_spec)
    env.close()
    save_checkpoint(run / "final.pt", {"agents": [agent.state_dict()], "names": ["real"],
                                       "agent_of_env": [0], "main": "real",
                                       "strategy": "sim_to_real"})
    res = diagnostics.failure_diagnosis(run, object_sets=("cubes",), num_scenes=2,
                                        picks_per_scene=2)
    assert set(res) == {"csar real (frozen)", "heuristic"}
    for row in res.values():
        s = row["real/cubes"]
        assert s["num_picks"] == 4
        failures = (s["failures_off_object"] + s["failures_unsealable_on_object"]
                    + s["failures_sealable"])
        assert failures == s["num_picks"] - s["successes"]


def test_best_pixel_by_kind_counts_every_visible_object_once_per_scene():
    res = diagnostics.best_pixel_by_kind({"heuristic": DepthHeuristicPolicy()}, _smoke(),
                                         robots=("sim",), object_set="cubes", num_scenes=2)
    (by_kind,) = res["heuristic"].values()
    assert set(res["heuristic"]) == {"sim/cubes"} and set(by_kind) == {"cube"}
    c = by_kind["cube"]
    assert 2 <= c["objects"] and 0 <= c["sealable"] <= c["objects"]
    assert c["rate"] == c["sealable"] / c["objects"]


def test_reset_failures_count_the_bin_picks_of_the_real_cells_reset():
    res = diagnostics.reset_failures(object_sets=("cubes",), num_cells=1, episodes=1, picks=2)
    assert set(res) == {"cubes"}
    assert 0 <= res["cubes"]["failures"] <= res["cubes"]["bin_picks"] <= 2


def test_the_diagnose_recipe_writes_its_results(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "diagnose.py"), "preset=smoke",
         "diagnostic=bottleneck", "strides=[2]", f"out_dir={tmp_path}"],
        capture_output=True, text=True, timeout=300, cwd=REPO, env=child_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads((tmp_path / "bottleneck.json").read_text())
    (row,) = out["results"].values()
    assert set(row) == {"sim/cubes"} and row["sim/cubes"]["num_picks"] == 4
    assert out["config"]["csar_preset"] == "smoke" and "machine" in out


def test_the_start_is_evaluated_greedily_from_the_cached_pretraining(tmp_path):
    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke",
                                              f"pretrain.cache_dir={tmp_path / 'pre'}"])
    res = diagnostics.evaluate_start(cfg, robots=("sim",), object_sets=("cubes",),
                                     num_scenes=1, picks_per_scene=2)
    name = f"pre-trained start, level {float(cfg.pretrain.level):.1f}"
    assert list(res["results"]) == [name]
    assert res["results"][name]["sim/cubes"]["num_picks"] == 2
    assert list(tmp_path.joinpath("pre").iterdir())  # the start went to the cache

"""Studies (multi-seed ablations) and the run checkpointer's atomicity."""

from __future__ import annotations

import csv
import json
import os
import platform
from pathlib import Path

import pytest
import torch

from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.experiments.studies import aggregate_runs, compose_csar_config, run_study
from csar_torchrl.training import load_checkpoint

REPO = Path(__file__).resolve().parents[2]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"
FAKE_SIM, FAKE_REAL = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"


def _summary(seed, hist, main="real", steps_to=None):
    return {"seed": seed, "main": main, "steps": len(hist), "history": {main: hist},
            "steps_to_threshold": {main: steps_to}, "final_success": {main: hist[-1]},
            "wall_time_s": 1.0}


def test_aggregate_counts_censored_seeds():
    agg = aggregate_runs({"a": [_summary(0, [1, 1], steps_to=2), _summary(1, [0, 0])]})["a"]
    assert agg["reached"] == "1/2"
    assert agg["steps_to_threshold_reached"]["mean"] == 2
    assert agg["steps_to_threshold_censored"]["mean"] == 2  # the censored seed counts its 2 steps
    assert agg["final_success"]["mean"] == 0.5


def test_compose_csar_config_presets_and_overrides():
    cfg = compose_csar_config(CSAR_CONFIG, preset="smoke", overrides=["num_sim=5", "+foo=1"])
    assert cfg.num_sim == 5 and cfg.foo == 1 and cfg.net.heightmap_size == 32
    assert cfg.env.sim.heightmap_resolution == pytest.approx(0.448 / 32)
    assert "hydra" not in cfg and "defaults" not in cfg
    with pytest.raises(ValueError, match="no preset"):
        compose_csar_config(CSAR_CONFIG, preset="nope")


def test_run_study_writes_results_and_reuses_runs(tmp_path):
    envs = [f"env.sim._target_={FAKE_SIM}", "+env.sim.cube_px=10", f"env.real._target_={FAKE_REAL}",
            "+env.real.cube_px=10"]
    common = [*envs, "pretrain.level=null", "total_steps=6", f"runs_root={tmp_path}"]
    variants = {"1 sim": ["num_sim=1"], "2 sim": ["num_sim=2"]}
    res = run_study("study", variants, config_dir=CSAR_CONFIG, seeds=[0, 1], out_dir=tmp_path,
                    preset="smoke", overrides=common, runs_dir=tmp_path / "runs")
    assert set(res["aggregate"]) == {"1 sim", "2 sim"} and res["errors"] == []
    rows = list(csv.DictReader(open(tmp_path / "study.csv")))
    assert [(r["variant"], r["seed"]) for r in rows] == [
        ("1 sim", "0"), ("1 sim", "1"), ("2 sim", "0"), ("2 sim", "1")]
    assert (tmp_path / "study.png").stat().st_size > 1000
    machine = json.loads((tmp_path / "study.json").read_text())["machine"]
    assert machine["cores"] == os.cpu_count() and machine["platform"] == platform.platform()
    # the two seeds differ; a second study with a shared variant reuses the finished runs
    r0, r1 = res["runs"]["1 sim"]
    assert r0["param_checksum"] != r1["param_checksum"]
    metrics = tmp_path / "runs" / "num_sim=1" / "seed0" / "metrics.json"
    stamp = metrics.stat().st_mtime_ns
    again = run_study("again", {"one": ["num_sim=1"]}, config_dir=CSAR_CONFIG, seeds=[0],
                      out_dir=tmp_path, preset="smoke", overrides=common,
                      runs_dir=tmp_path / "runs")
    assert metrics.stat().st_mtime_ns == stamp
    assert again["runs"]["one"][0]["param_checksum"] == r0["param_checksum"]


class _Agent:
    def __init__(self):
        self.dumped = None

    def dump_replay(self, path):
        Path(path).mkdir()
        (Path(path) / "data.pt").write_bytes(b"replay")

    def load_replay(self, path):
        self.dumped = (Path(path) / "data.pt").read_bytes()


def test_checkpointer_atomic_latest_and_pruning(tmp_path):
    ck = RunCheckpointer(tmp_path, keep=2)
    agents = [_Agent(), _Agent()]
    for step in (5, 10, 15):
        ck.save(step, {"w": torch.full((2,), float(step))}, agents)
    assert sorted(p.name for p in tmp_path.glob("step_*")) == ["step_000010", "step_000015"]
    assert ck.latest_step() == 15
    # a save killed half-way leaves a temp folder and no new LATEST: the last one still loads
    (tmp_path / ".tmp-step_000020-999").mkdir()
    (tmp_path / ".tmp-step_000020-999" / "state.pt").write_bytes(b"torn")
    state = ck.load(agents)
    assert state["step"] == 15 and torch.equal(state["w"], torch.full((2,), 15.0))
    assert agents[1].dumped == b"replay"
    # a checkpoint with fewer replays than agents is refused with a clear message
    with pytest.raises(FileNotFoundError, match="fewer agents"):
        ck.load([_Agent(), _Agent(), _Agent()])
    ck.save(20, {"w": torch.zeros(1)}, agents)  # cleans the stale temp folder
    assert not (tmp_path / ".tmp-step_000020-999").exists()
    assert load_checkpoint(tmp_path / "step_000020" / "state.pt")["step"] == 20

"""Studies (the report of a multirun's run folders, the study configs) and the run
checkpointer's atomicity (the multirun itself: tests/recipes/test_study_recipes.py)."""

from __future__ import annotations

import csv
import json
import os
import platform
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.experiments.studies import (
    aggregate_runs,
    format_study,
    study_report,
    swept_keys,
)
from csar_torchrl.training import load_checkpoint

REPO = Path(__file__).resolve().parents[2]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"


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


def _run_folder(path, *, seed, num_sim, hist, frozen=None, finished=True):
    """A run folder as a csar job leaves it (config.yaml, metrics.json, frozen_eval.json)."""
    path.mkdir(parents=True)
    OmegaConf.save(OmegaConf.create({"seed": seed, "num_sim": num_sim, "run_dir": None,
                                     "agent": {"lr": 1e-3}, "metrics": {"threshold": 0.8}}),
                   path / "config.yaml")
    if not finished:
        return
    summary = {"strategy": "sim_and_real", "num_sim": num_sim, "seed": seed, "main": "real",
               "steps": len(hist), "window": 2, "threshold": 0.8,
               "steps_to_threshold": {"real": None}, "final_success": {"real": hist[-1]},
               "history": {"real": hist}, "topology": "star", "order": "cta",
               "wall_time_s": 2.0}
    (path / "metrics.json").write_text(json.dumps(summary))
    if frozen is not None:
        history = [{"step": step, "online": 0.5, "cells": {"real/cubes": {"success": rate}}}
                   for step, rate in frozen]
        (path / "frozen_eval.json").write_text(json.dumps(
            {"every": 2, "threshold": 0.8, "num_picks": 10, "history": {"real": history}}))


def test_study_report_groups_swept_keys_and_reports_frozen_steps(tmp_path):
    sweep = tmp_path / "sweep"
    _run_folder(sweep / "0", seed=0, num_sim=1, hist=[0, 1, 1, 1], frozen=[(2, 0.5), (4, 0.9)])
    _run_folder(sweep / "1", seed=1, num_sim=1, hist=[0, 0, 1, 0], frozen=[(2, 0.3), (4, 0.6)])
    _run_folder(sweep / "2", seed=0, num_sim=3, hist=[1, 1, 1, 1], frozen=[(2, 0.8), (4, 1.0)])
    _run_folder(sweep / "3", seed=1, num_sim=3, hist=[1], finished=False)  # killed
    OmegaConf.save(OmegaConf.create({"hydra": {"sweeper": {"params": {"num_sim": "1,3"}},
                                               "overrides": {"task": ["seed=0,1", "x=1"]}}}),
                   sweep / "multirun.yaml")
    assert swept_keys(sweep) == ["num_sim", "seed"]
    res = study_report([sweep], name="study", out_dir=tmp_path / "out")
    assert res["variant_keys"] == ["num_sim"]
    assert res["variant_order"] == ["1 sim + 1 real", "3 sim + 1 real"]
    one, three = res["aggregate"]["1 sim + 1 real"], res["aggregate"]["3 sim + 1 real"]
    assert one["seeds"] == [0, 1] and three["seeds"] == [0]
    assert one["final_success"]["mean"] == 0.5 and one["mean_success"]["mean"] == 0.5
    frozen = one["frozen_steps_to_threshold"]["real/cubes"]
    assert frozen["per_seed"] == [4, None] and frozen["reached"] == "1/2"
    assert frozen["censored"]["mean"] == 4  # the seed that never reached it counts its 4 steps
    assert three["frozen_steps_to_threshold"]["real/cubes"]["per_seed"] == [2]
    assert one["frozen_final_success"]["real/cubes"]["mean"] == pytest.approx(0.75)
    assert [e["run_dir"] for e in res["errors"]] == [str(sweep / "3")]
    assert res["config"] == {"agent.lr": 1e-3, "metrics.threshold": 0.8}
    rows = list(csv.DictReader(open(tmp_path / "out" / "study.csv")))
    assert [(r["variant"], r["seed"], r["frozen_steps_to_threshold[real/cubes]"]) for r in rows] \
        == [("1 sim + 1 real", "0", "4"), ("1 sim + 1 real", "1", ""), ("3 sim + 1 real", "0", "2")]
    assert (tmp_path / "out" / "study.png").stat().st_size > 1000
    machine = json.loads((tmp_path / "out" / "study.json").read_text())["machine"]
    assert machine["cores"] == os.cpu_count() and machine["platform"] == platform.platform()
    table = format_study(res)
    assert "frozen steps to 80 % real/cubes" in table.splitlines()[0]
    assert "4 +- 0 (1/2)" in table.splitlines()[1]
    # without multirun.yaml the variant keys are the config keys whose values differ
    (sweep / "multirun.yaml").unlink()
    assert study_report([sweep], name="again")["variant_keys"] == ["num_sim"]


def test_every_study_config_sweeps_keys_of_a_valid_csar_config():
    studies = sorted(p.stem for p in (CSAR_CONFIG / "study").glob("*.yaml"))
    assert studies == ["num_sim", "pretrain", "sim_to_real", "topology"]
    for study in studies:
        with initialize_config_dir(str(CSAR_CONFIG), version_base=None):
            cfg = compose("config", overrides=[f"+study={study}"], return_hydra_config=True)
        params = cfg.hydra.sweeper.params
        assert params["seed"] == "0,1,2" and len(params) >= 2
        assert cfg.hydra.callbacks.study_report.name == f"csar_{study}"
        task = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
        validate_recipe_config("csar", task)  # the study adds no key to the run's config
        for key in params:
            assert OmegaConf.select(task, key, default="missing") != "missing", (study, key)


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


def test_paired_contrasts_pair_variants_by_seed_and_censor_never_reached():
    from csar_torchrl.experiments.paired_stats import paired_contrasts
    from csar_torchrl.experiments.studies import format_contrasts

    def run(seed, hit, auc, novel):
        return {"seed": seed, "steps": 270, "frozen": {
            "steps_to_threshold": {"real/cubes": hit},
            "final_success": {"real/cubes": 0.9, "real/novel": novel},
            "auc": {"real/cubes": auc}}}

    grouped = {
        "sim-to-real": [run(s, None if s == 2 else 150, 0.5, 0.6) for s in range(4)],
        "sim-and-real": [run(s, 60 + s, 0.7, 0.8) for s in (0, 1, 2, 3, 9)],
    }
    (c,) = paired_contrasts(grouped, reference="sim-to-real")
    assert c["seeds"] == [0, 1, 2, 3]  # seed 9 has no partner
    steps = c["frozen_steps_to_threshold"]
    assert steps["diffs"] == [60 - 150, 61 - 150, 62 - 270, 63 - 150]  # never -> 270
    assert steps["p_sign_flip"] == 0.125 and steps["signs"]["<0"] == 4
    assert c["frozen_auc"]["diff_mean"] == pytest.approx(0.2)
    assert c["frozen_final_success"]["cell"] == "real/novel"
    table = format_contrasts([c], markdown=True)
    assert "| sim-and-real - sim-to-real | frozen_steps_to_threshold (real/cubes) | 4 |" in table
    with pytest.raises(ValueError, match="not a variant"):
        paired_contrasts(grouped, reference="nope")


def test_a_contrast_reference_may_be_a_label_a_key_value_or_a_value():
    from csar_torchrl.experiments.paired_stats import variant_named

    variants = {"sim-to-real (real alone)": ["strategy=sim_to_real"],
                "sim-and-real (CSAR)": ["strategy=sim_and_real"]}
    for name in ("sim-to-real (real alone)", "strategy=sim_to_real", "sim_to_real"):
        assert variant_named(name, variants) == "sim-to-real (real alone)"
    assert variant_named(None, variants) is None
    with pytest.raises(ValueError, match="names 0 variants"):
        variant_named("shared_replay", variants)

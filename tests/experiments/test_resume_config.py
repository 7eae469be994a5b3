"""Run folders on resume and reuse: config changes refused, atomic CSV rewrite, no duplicate rows,
the config logged as hyper-parameters, W&B options, hydra's output folder honoured."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir

from csar_torchrl.experiments import run_experiment
from csar_torchrl.experiments import run_logger as run_dir_mod  # RunLogger, its csv, get_logger
from csar_torchrl.experiments.run_dir import ConfigChangedError, RunDirError, write_run_config
from csar_torchrl.experiments.run_logger import logger_from_config

REPO = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO / "recipes" / "config" / "csar"
FAKE_SIM, FAKE_REAL = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"
FAST = [f"env.sim._target_={FAKE_SIM}", "+env.sim.cube_px=10", f"env.real._target_={FAKE_REAL}",
        "+env.real.cube_px=10", "pretrain.level=null", "total_steps=6", "checkpoint.every=3",
        "num_sim=1"]
ROWS = Path("logs/csv/scalars/real/success_rate.csv")


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(str(CONFIG_DIR), version_base=None):
        return compose("config", overrides=[
            "preset=smoke", f"runs_root={tmp_path / 'runs'}", *FAST,
            f"pretrain.cache_dir={tmp_path / 'pretrained'}", f"run_dir={tmp_path / 'run'}",
            *overrides])


def _steps(path: Path) -> list[int]:
    return [int(r.split(",")[0]) for r in path.read_text().splitlines()]


@pytest.fixture
def finished_run(tmp_path):
    run_experiment(_cfg(tmp_path))
    return tmp_path / "run"


def test_resume_with_changed_experiment_is_refused_naming_each_key(tmp_path, finished_run):
    # (the fresh run logged its config as hyper-parameters)
    hparams = (finished_run / "logs/csv/texts/hparams0.txt").read_text()
    assert "agent.lr: 0.001" in hparams and "consensus.topology: star" in hparams
    assert "checkpoint.every: 3" in hparams
    before = (finished_run / "config.yaml").read_text()
    for overrides, keys in [(["seed=1"], ["seed: 0 in the run, 1 now"]),
                            (["consensus.topology=complete", "checkpoint.every=2"],
                             ["consensus.topology: 'star' in the run, 'complete' now",
                              "checkpoint.every: 3 in the run, 2 now"])]:
        with pytest.raises(ConfigChangedError) as err:
            run_experiment(_cfg(tmp_path, "resume=true", *overrides))
        for key in keys:
            assert key in str(err.value)
        assert "resume_allow_changes=[" in str(err.value)
        assert (finished_run / "config.yaml").read_text() == before  # not overwritten
    # operational keys may change; an allowed key is accepted and recorded
    resumed = run_experiment(_cfg(tmp_path, "resume=true", "progress=false", "total_steps=7",
                                  "agent.lr=0.002", "resume_allow_changes=[agent.lr]"))
    assert resumed["steps"] == 7
    assert yaml.safe_load((finished_run / "config.yaml").read_text())["agent"]["lr"] == 0.002
    assert (finished_run / "config.prev-1.yaml").read_text() == before
    assert _steps(finished_run / ROWS) == list(range(1, 8))  # 4..6 rewritten once, 7 appended


def test_reusing_a_run_folder_without_resume_never_duplicates_rows(tmp_path, finished_run):
    rows = (finished_run / ROWS).read_text()
    with pytest.raises(RunDirError, match="resume=true to continue it, overwrite=true"):
        run_experiment(_cfg(tmp_path))
    assert (finished_run / ROWS).read_text() == rows
    # overwrite=true starts over: one row per step, no leftovers of the old run
    again = run_experiment(_cfg(tmp_path, "overwrite=true", "total_steps=4"))
    assert again["steps"] == 4 and _steps(finished_run / ROWS) == [1, 2, 3, 4]
    # and a logger that would append to existing CSV logs refuses (train() called directly)
    with pytest.raises(RunDirError, match="duplicate"):
        run_dir_mod.RunLogger(finished_run, backend="csv", exp_name="csv")


def test_resume_time_csv_rewrite_is_atomic(tmp_path, monkeypatch):
    folder = tmp_path / "logs" / "csv"
    log = run_dir_mod.RunLogger(tmp_path, backend="csv", exp_name="csv")
    for step in range(1, 6):
        log.log({"real/success_rate": step / 10}, step)
    path = next(folder.rglob("*.csv"))
    before = path.read_text()
    assert _steps(path) == [1, 2, 3, 4, 5]

    class Killed(BaseException):
        pass

    class DyingWriter:
        def __init__(self, f):
            self.f = f

        def writerows(self, rows):
            self.f.write("1,0.1\n")  # part of the new content, then the process dies
            raise Killed

    monkeypatch.setattr(run_dir_mod.csv, "writer", DyingWriter)
    with pytest.raises(Killed):
        run_dir_mod.RunLogger(tmp_path, backend="csv", exp_name="csv", resume_step=3)
    assert path.read_text() == before  # the old rows, not an emptied or half-written file
    monkeypatch.undo()
    run_dir_mod.RunLogger(tmp_path, backend="csv", exp_name="csv", resume_step=3)
    assert _steps(path) == [1, 2, 3]
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no temp files left


def test_wandb_project_group_mode_and_config_reach_torchrl(tmp_path, monkeypatch):
    seen = {}

    def fake_get_logger(backend, log_dir, exp_name, **kwargs):  # wandb is not installed here
        seen.update(backend=backend, exp_name=exp_name, **kwargs)
        return None

    monkeypatch.setattr(run_dir_mod, "get_logger", fake_get_logger)
    logger_from_config(tmp_path, {"backend": "wandb", "exp_name": "csar-s0",
                                  "project_name": "proj", "group_name": "study1",
                                  "mode": "offline"}, hparams={"agent": {"lr": 0.001}})
    assert seen["backend"] == "wandb" and seen["exp_name"] == "csar-s0"
    assert seen["wandb_kwargs"] == {"project": "proj", "group": "study1", "mode": "offline",
                                    "config": {"agent.lr": 0.001}}


def test_write_run_config_keeps_the_file_on_an_unchanged_resume(tmp_path):
    cfg = {"seed": 0, "agent": {"lr": 0.001}, "resume": False}
    path = write_run_config(tmp_path, cfg)
    stamp = path.stat().st_mtime_ns
    write_run_config(tmp_path, {**cfg, "resume": True}, resume=True)
    assert path.stat().st_mtime_ns == stamp
    with pytest.raises(ConfigChangedError, match="agent.lr: 0.001 in the run, 0.01 now"):
        write_run_config(tmp_path, {**cfg, "agent": {"lr": 0.01}}, resume=True)


def test_resume_accepts_an_option_added_since_at_the_value_that_changes_nothing(tmp_path):
    old = {"seed": 0, "agent": {"lr": 0.001}, "real_agent": {}, "resume": False}
    write_run_config(tmp_path, old)  # written before agent.dense_reward_weight existed
    new = {**old, "agent": {"lr": 0.001, "dense_reward_weight": 0.0,
                            "explore_local_fraction": 0.0}, "resume": True}
    write_run_config(tmp_path, new, resume=True)
    with pytest.raises(ConfigChangedError, match="agent.dense_reward_weight: \\(absent\\)"):
        write_run_config(tmp_path, {**new, "agent": {"lr": 0.001, "dense_reward_weight": 1.0}},
                         resume=True)
    # a run from before the refinement resumes without one, not with one
    grown = {**new, "pretrain": {"net": {"refine_width": 0}}}
    write_run_config(tmp_path, {**grown, "net": {"refine_width": 0}}, resume=True)
    with pytest.raises(ConfigChangedError, match="net.refine_width: \\(absent\\)"):
        write_run_config(tmp_path, {**grown, "net": {"refine_width": 16}}, resume=True)


def test_a_run_saved_with_a_renamed_key_is_refused_naming_the_new_key(tmp_path):
    """No silent translation: ``checkpoint.reset_envs`` (before ``checkpoint.env_resync``)."""
    old = {"seed": 0, "checkpoint": {"every": 50, "reset_envs": "none"}, "resume": False}
    write_run_config(tmp_path, old)
    new = {**old, "checkpoint": {"every": 50, "env_resync": "never"}, "resume": True}
    with pytest.raises(ConfigChangedError) as err:
        write_run_config(tmp_path, new, resume=True)
    assert ("checkpoint.reset_envs='none', a key renamed since the run was written: it is now "
            "checkpoint.env_resync (rebuild | reseed | never; 'none' is now 'never')"
            ) in str(err.value)


def test_hydra_run_dir_is_honoured(tmp_path):
    """``hydra.run.dir=...`` (no run_dir) puts the run's files there, not under runs/."""
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = tmp_path / "hydra_out"
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "csar.py"), "preset=smoke", *FAST,
         "total_steps=2", f"hydra.run.dir={out}", f"pretrain.cache_dir={tmp_path / 'pre'}"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert (out / "metrics.json").is_file() and _steps(out / ROWS) == [1, 2]
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("content", [b"[" * 100000, b"\xff\xfe", b"key: value: other",
                                     b"- 1\n- 2", b"a: 1\n" * 300000])
def test_a_corrupted_saved_config_is_a_run_dir_error_naming_the_fix(tmp_path, content):
    from csar_torchrl.experiments.run_dir import check_resume_config

    (tmp_path / "config.yaml").write_bytes(content)
    with pytest.raises(RunDirError, match="config.yaml.*start a new run_dir"):
        check_resume_config(tmp_path, {"a": 1})

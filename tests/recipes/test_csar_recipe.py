"""recipes/csar.py end to end: files of a run, strategy switching, sim-to-real, SIGKILL + resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from csar_torchrl.experiments import run_experiment
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import load_checkpoint, steps_to_threshold

REPO = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO / "recipes" / "config" / "csar"
FAKE_SIM, FAKE_REAL = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"
# synthetic envs: the loop logic at 0.05 s per iteration (the real envs are used in the e2e test)
STANDIN_ENVS = [
    f"env.sim._target_={FAKE_SIM}", "+env.sim.cube_px=10",
    f"env.real._target_={FAKE_REAL}", "+env.real.cube_px=10",
]


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(str(CONFIG_DIR), version_base=None):
        return compose("config", overrides=[
            "preset=smoke", f"runs_root={tmp_path / 'runs'}",
            f"pretrain.cache_dir={tmp_path / 'pretrained'}", *overrides])


def test_csar_smoke_run_writes_logs_plot_checkpoints(tmp_path):
    """2 sim (SimUR5Env) + 1 real (RealUR5Env over simulated hardware), a handful of steps."""
    cfg = _cfg(tmp_path, "total_steps=8", f"run_dir={tmp_path / 'run'}")
    s = run_experiment(cfg)
    run = tmp_path / "run"
    assert s["steps"] == 8 and set(s["history"]) == {"sim0", "sim1", "real"}
    assert s["num_mixes"] == 8 and s["topology"] == "star" and s["order"] == "cta"
    assert (run / "config.yaml").read_text().count("RealUR5Env") == 1
    rows = (run / "logs/csv/scalars/real/success_rate.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == list(range(1, 9))
    for name in ("sim0", "sim1", "real"):
        assert (run / f"logs/csv/scalars/{name}/loss.csv").is_file()
    assert (run / "plots/success.png").stat().st_size > 1000
    ckpt = run / "checkpoints" / (run / "checkpoints/LATEST").read_text()
    assert ckpt.name == "step_000005"
    assert {p.name for p in ckpt.iterdir()} == {"state.pt", "MANIFEST.json", "replay_0", "replay_1",
                                              "replay_2"}
    state = load_checkpoint(ckpt / "state.pt")
    assert state["step"] == 5 and len(state["loop"]["agents"]) == 3
    assert len(load_checkpoint(run / "final.pt")["agents"]) == 3
    assert json.loads((run / "metrics.json").read_text())["history"] == s["history"]
    assert Path(s["pretrained"]["cache"], "level_0.30.pt").is_file()


def test_switch_to_csar_at_pretrain_threshold(tmp_path):
    cfg = _cfg(tmp_path, *STANDIN_ENVS, "total_steps=0", "pretrain.level=0.5",
               "pretrain.max_steps=200")
    summary = run_experiment(cfg)
    pre = summary["pretrained"]
    cache = Path(pre["cache"])
    pre_run = json.loads((cache / "metrics.json").read_text())
    hist = pre_run["history"]["sim0"]
    # pre-training stopped exactly where the windowed sim success first reached each level
    for level in (0.3, 0.5):
        first = steps_to_threshold(hist, threshold=level, window=cfg.metrics.window)
        assert pre_run["levels_reached"][f"{level:.2f}"] == first
        assert load_checkpoint(cache / f"level_{level:.2f}.pt")["step"] == first
    assert pre["step"] == len(hist) == pre_run["levels_reached"]["0.50"]
    assert not (cache / "level_0.70.pt").exists()  # never trained past the requested level
    # and CSAR starts every agent (2 sim + real) from exactly that model
    state = load_checkpoint(cache / "level_0.50.pt")["agent"]
    net = SuctionNet("lite", heightmap_size=32)
    net.load_state_dict(state["net"])
    net_sum = float(sum(p.detach().double().sum() for p in net.parameters()))
    assert summary["param_checksum"] == pytest.approx([net_sum] * 3, rel=1e-9)
    # a second request is served from the cache (no new pre-training steps)
    again = run_experiment(_cfg(tmp_path, *STANDIN_ENVS, "total_steps=0", "pretrain.level=0.3",
                                "pretrain.max_steps=200"))
    assert again["pretrained"]["step"] == pre_run["levels_reached"]["0.30"]
    assert json.loads((cache / "metrics.json").read_text()) == pre_run


def test_sim_to_real_never_mixes(tmp_path, monkeypatch):
    from csar_torchrl.consensus import ConsensusMixer

    def boom(*args, **kwargs):
        raise AssertionError("sim_to_real must never build or call a consensus mixer")

    monkeypatch.setattr(ConsensusMixer, "__init__", boom)
    monkeypatch.setattr(ConsensusMixer, "mix", boom)
    for strategy in ("sim_to_real", "shared_replay"):
        s = run_experiment(_cfg(tmp_path, *STANDIN_ENVS, f"strategy={strategy}",
                                "total_steps=6"))
        assert s["num_mixes"] == 0 and s["steps"] == 6 and s["main"] == "real"
    assert set(s["history"]) == {"sim0", "sim1", "real"}  # shared_replay: one net, 3 robots


def _run_recipe(*args, timeout=240):
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return subprocess.Popen([sys.executable, str(REPO / "recipes" / "csar.py"), *args],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_resume_after_sigkill_matches_uninterrupted(tmp_path):
    # real envs (PyBullet sim + simulated hardware), 2 sim + 1 real, 32x32
    common = ["pretrain.level=null", "total_steps=20", "checkpoint.every=5",
              f"runs_root={tmp_path / 'runs'}"]
    ref = run_experiment(_cfg(tmp_path, *common, f"run_dir={tmp_path / 'ref'}"))

    killed_dir = tmp_path / "killed"
    common.insert(0, "preset=smoke")
    proc = _run_recipe(*common, f"run_dir={killed_dir}")
    # a deterministic kill point: after the checkpoint at step 10, once step 12 is logged (the
    # resumed run drops and logs again steps 11-12 and does the rest from step 10's state)
    latest = killed_dir / "checkpoints" / "LATEST"
    log = killed_dir / "logs" / "csv" / "scalars" / "real" / "success_rate.csv"
    kill_at = "after checkpoint step 10, once step 12 was logged"

    def _logged_steps() -> list[int]:
        text = log.read_text() if log.exists() else ""
        return [int(float(row.split(",")[0])) for row in text.splitlines() if row.strip()]

    t0 = time.time()
    while proc.poll() is None and time.time() - t0 < 240:
        if latest.exists() and latest.read_text().strip() >= "step_000010" and \
                max(_logged_steps(), default=-1) >= 12:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    out, _ = proc.communicate()
    assert proc.returncode == -signal.SIGKILL, f"run ended before the kill ({kill_at}):\n{out}"
    assert not (killed_dir / "metrics.json").exists()

    resumed = _run_recipe(*common, f"run_dir={killed_dir}", "resume=true")
    out, _ = resumed.communicate(timeout=240)
    assert resumed.returncode == 0, out
    got = json.loads((killed_dir / "metrics.json").read_text())
    for key in ("history", "steps_to_threshold", "final_success", "param_checksum", "num_mixes"):
        assert got[key] == ref[key], f"{key} differs after resume (kill {kill_at})"
    # the logs of the resumed run hold each step once, as the uninterrupted run's do
    rel = Path("logs/csv/scalars/real/success_rate.csv")
    assert (killed_dir / rel).read_text() == (tmp_path / "ref" / rel).read_text()


def test_pretrain_cache_levels_do_not_depend_on_request_order(tmp_path):
    from csar_torchrl.experiments import ensure_pretrained

    def cfg(name):
        # binary reward: with 8 cm fake cubes (6 px at 14 mm) the graded reward pays ~0 off the
        # centre and pre-training to 0.6 takes ~95 steps instead of ~26; the stride-4 net without
        # augmentation learns slowly enough on the fake cubes that 0.3 and 0.6 are different steps
        return _cfg(tmp_path, f"env.sim._target_={FAKE_SIM}", "+env.sim.cube_px=6",
                    "+env.sim.reward=binary", "net.lite_stride=4", "agent.augment=false",
                    f"pretrain.cache_dir={tmp_path / name}", "pretrain.max_steps=300",
                    "checkpoint.every=4", "metrics.window=10")

    stepwise = cfg("stepwise")
    low, info_low = ensure_pretrained(stepwise, 0.3)    # stops at 0.3 ...
    high, info_high = ensure_pretrained(stepwise, 0.6)  # ... then resumes from its checkpoint
    direct, info_direct = ensure_pretrained(cfg("direct"), 0.6)
    assert info_low["step"] < info_high["step"] == info_direct["step"]
    for key, value in direct["net"].items():
        assert torch.equal(high["net"][key], value), key


def test_lite_paper_curve_path_smoke(tmp_path):
    """preset=lite_paper on the real envs at a tiny size: the frozen curve from step 0, the
    end-only cells, the kept policies and load_policy at every evaluated step."""
    from csar_torchrl.experiments.frozen_eval import kept_policy_steps, load_policy

    with initialize_config_dir(str(CONFIG_DIR), version_base=None):
        cfg = compose("config", overrides=[
            "preset=lite_paper", "net.heightmap_size=32", "num_sim=1", "total_steps=3",
            "frozen_eval.every=3", "frozen_eval.num_scenes=1", "frozen_eval.picks_per_scene=2",
            "pretrain.level=null", "env.real.camera_resolution=[160,90]", "logger.backend=none",
            "progress=false", f"runs_root={tmp_path / 'runs'}", f"run_dir={tmp_path / 'run'}"])
    s = run_experiment(cfg)
    run = tmp_path / "run"
    fe = json.loads((run / "frozen_eval.json").read_text())
    assert [e["step"] for e in fe["history"]["real"]] == [0, 3]
    assert sorted(fe["history"]["real"][-1]["cells"]) == ["real/cubes", "real/cylinders",
                                                           "real/novel"]
    assert fe["history"]["real"][0]["cells"]["real/cubes"]["num_picks"] == 2
    assert set(s["frozen_eval"]["start"]) == {"real", "sim0"}
    for robot in ("real", "sim0"):
        assert kept_policy_steps(run, robot) == [0, 3]
        for step in (0, 3):
            assert not load_policy(run, robot, step=step).training

"""recipes/pretrain_sim.py end to end on the real SimUR5Env (preset=smoke), with resume.

It is strategy ``sim_only`` of the one runner: the runner's checkpoints and logs, resumed from
the last checkpoint, replaying the same steps as an uninterrupted run.
"""

import csv
import json
import subprocess
import sys
from pathlib import Path

import torch
import yaml

from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.training import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "pretrain_sim.py"


def _run(*overrides, check=True):
    proc = subprocess.run([sys.executable, str(RECIPE), "preset=smoke", *overrides],
                          capture_output=True, text=True, timeout=180, cwd=ROOT)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _rows(path):
    with open(path) as f:
        return [(int(float(s)), float(v)) for s, v in csv.reader(f)]


def test_smoke_run_then_resume(tmp_path):
    run_dir = tmp_path / "run"
    # no run_dir: the run's files go to hydra's output folder; a target it cannot reach
    _run(f"hydra.run.dir={run_dir}", "train.max_steps=8", "train.checkpoint_every=4",
         "train.success_target=1.0")
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    smoke = yaml.safe_load((ROOT / "recipes" / "config" / "pretrain_sim" / "preset"
                            / "smoke.yaml").read_text())
    assert cfg["env"]["heightmap_size"] == smoke["env"]["heightmap_size"]  # the preset's, saved
    assert isinstance(cfg["agent"]["use_action_mask"], bool)  # saved resolved, not "${...}"
    ck = RunCheckpointer(run_dir / "checkpoints")
    assert ck.latest_step() == 4  # the runner's checkpoint format, the last before the end
    state = load_checkpoint(ck.latest() / "state.pt")
    assert state["loop"]["agents"][0]["step"] == 4 and (ck.latest() / "replay_0").is_dir()
    assert set(state["rng"]) >= {"python", "numpy", "torch"}
    assert load_checkpoint(run_dir / "final.pt")["agents"][0]["step"] == 8
    first = json.loads((run_dir / "metrics.json").read_text())
    assert first["strategy"] == "sim_only" and first["steps"] == 8
    scalars = run_dir / "logs" / "pretrain_sim" / "scalars" / "sim0"
    assert [s for s, _ in _rows(scalars / "success_rate.csv")] == list(range(1, 9))
    eps = [v for _, v in _rows(scalars / "epsilon.csv")]
    assert eps == sorted(eps, reverse=True) and eps[0] < 0.5

    # a second run in the same folder must not silently overwrite it
    refused = _run(f"run_dir={run_dir}", check=False)
    assert refused.returncode != 0 and "resume=true" in refused.stderr

    # resume with a changed experiment is refused, naming the key; config.yaml is kept
    before = (run_dir / "config.yaml").read_text()
    changed = _run(f"run_dir={run_dir}", "resume=true", "train.checkpoint_every=4",
                   "train.success_target=1.0", "seed=3", check=False)
    assert changed.returncode != 0 and "seed: 0 in the run, 3 now" in changed.stderr
    assert "resume_allow_changes=[seed]" in changed.stderr
    assert (run_dir / "config.yaml").read_text() == before

    # resume from step 4 to 12 (max_steps may grow): steps 5-8 replay exactly, the CSV log
    # has each step once, and the run goes on
    _run(f"run_dir={run_dir}", "resume=true", "train.max_steps=12", "train.checkpoint_every=4",
         "train.success_target=1.0")
    assert (run_dir / "config.yaml").read_text() == before
    second = json.loads((run_dir / "metrics.json").read_text())
    assert second["steps"] == 12 and second["history"]["sim0"][:8] == first["history"]["sim0"]
    assert [s for s, _ in _rows(scalars / "loss.csv")] == list(range(1, 13))
    state2 = load_checkpoint(RunCheckpointer(run_dir / "checkpoints").latest() / "state.pt")
    assert state2["step"] == 8
    final = load_checkpoint(run_dir / "final.pt")["agents"][0]
    assert final["step"] == 12
    assert final["exploration"]["eps"] < state["loop"]["agents"][0]["exploration"]["eps"]
    net = load_checkpoint(run_dir / "final_net.pt")["net"]
    assert torch.equal(net["head.2.weight"], final["net"]["head.2.weight"])
    assert not torch.equal(net["head.2.weight"], state["loop"]["agents"][0]["net"]["head.2.weight"])


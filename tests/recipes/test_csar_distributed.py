"""recipes/csar_distributed.py with 3 real processes on 127.0.0.1 (gloo): smoke, faults, restart.

Real envs (2 x SimUR5Env + 1 RealUR5Env over simulated hardware), lite net, 32x32 heightmaps.
"""

from __future__ import annotations

import datetime
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from torchrl.data import Categorical

from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.experiments.distributed_run import EXIT_PEER_FAILURE, rank_names
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import PixelDQNAgent, load_checkpoint
from tests._launch import REPO, child_env, free_port
from tests.recipes.faults import fault_args

RECIPE = str(REPO / "recipes" / "csar_distributed.py")
# 3 ranks per run: one distributed test at a time under pytest-xdist (Makefile: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("distributed")
WORLD = 3
ROBOTS = ["real", "sim0", "sim1"]  # real_rank: 0


def _smoke_args(tmp: Path, *extra: str) -> list[str]:
    return ["preset=smoke", f"run_dir={tmp / 'run'}", f"runs_root={tmp / 'runs'}", *extra]


def _torchrun(tmp: Path, *extra: str, max_restarts: int = 0, timeout: float = 400):
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc-per-node={WORLD}",
           f"--max-restarts={max_restarts}", "--master-addr=127.0.0.1",
           f"--master-port={free_port()}", "--monitor-interval=0.2", RECIPE,
           # torchrun's store listens on every interface: the run refuses unless accepted
           *_smoke_args(tmp, "dist.allow_exposed_store=true", *extra)]
    return subprocess.run(cmd, cwd=REPO, env=child_env(), capture_output=True, text=True,
                          timeout=timeout)


def _log_time(line: str) -> datetime.datetime:
    return datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")


@pytest.fixture(scope="module")
def pretrain_args(tmp_path_factory):
    """Sim pre-training to 0.3 (cached: the first rank pre-trains, the others wait on its lock)."""
    cache = tmp_path_factory.mktemp("pretrained")
    return ["pretrain.level=0.3", "pretrain.max_steps=80", f"pretrain.cache_dir={cache}"]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, pretrain_args):
    """One uninterrupted 12-step run (checkpoints at 5 and 10), shared by the tests below."""
    tmp = tmp_path_factory.mktemp("smoke")
    t0 = time.monotonic()
    res = _torchrun(tmp, f"real_host={socket.gethostname()}", *pretrain_args)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-6000:]
    return tmp / "run", time.monotonic() - t0, res


def test_rank_names_and_real_rank_validation():
    assert rank_names(3, 0) == ROBOTS and rank_names(3, 2) == ["sim0", "sim1", "real"]
    with pytest.raises(ValueError, match="real_rank=3 but the job has 3 ranks"):
        rank_names(3, 3)


def test_torchrun_smoke_writes_per_rank_checkpoints_and_logs(smoke_run):
    run, wall, res = smoke_run
    assert "distributed CSAR done: 3 ranks" in res.stdout
    s = json.loads((run / "metrics.json").read_text())
    assert s["robots"] == ROBOTS and s["world_size"] == WORLD and s["backend"] == "gloo"
    assert s["resumed_from"] == 0 and s["attempt"] == 0 and s["num_mixes"] == 12
    assert s["dropped"] == []
    assert s["pretrained"]["level"] == 0.3  # every rank started from the same cached model
    assert Path(s["pretrained"]["cache"], "level_0.30.pt").is_file()
    assert {n: len(h) for n, h in s["history"].items()} == {n: 12 for n in ROBOTS}
    assert len(set(s["param_checksum"])) == WORLD  # three agents, not one copied net
    assert (run / "plots" / "success.png").stat().st_size > 1000
    for r, name in enumerate(ROBOTS):
        rd = run / f"rank{r}"
        rows = (rd / f"logs/csv/scalars/{name}/success_rate.csv").read_text().splitlines()
        assert [int(x.split(",")[0]) for x in rows] == list(range(1, 13))
        dis = (rd / "logs/csv/scalars/consensus/disagreement.csv").read_text().splitlines()
        assert [int(x.split(",")[0]) for x in dis] == [5, 10]
        assert float(dis[0].split(",")[1]) > 0
        ck = RunCheckpointer(rd / "checkpoints")
        assert ck.latest_step() == 10
        assert sorted(p.name for p in (rd / "checkpoints").glob("step_*")) == [
            "step_000005", "step_000010"]
        state = load_checkpoint(ck.latest() / "state.pt")
        assert state["step"] == 10 and len(state["loop"]["agents"]) == 1
        assert state["loop"]["num_mixes"] == 10
        assert load_checkpoint(rd / "final.pt")["name"] == name
        assert json.loads((rd / "metrics.json").read_text())["robot"] == name
        assert f"drives {name}" in (rd / "train.log").read_text()
    print(f"smoke run: {wall:.1f} s wall")


def test_torchrun_restart_resumes_from_last_common_checkpoint(tmp_path, smoke_run,
                                                              pretrain_args):
    """Rank 1 SIGKILLs itself at step 8 (attempt 0); torchrun restarts all; resume at step 5."""
    res = _torchrun(tmp_path, fault_args(1, 8), *pretrain_args, max_restarts=1)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-6000:]
    run = tmp_path / "run"
    s = json.loads((run / "metrics.json").read_text())
    assert s["resumed_from"] == 5 and s["attempt"] == 1
    log1 = (run / "rank1" / "train.log").read_text()
    assert "fault injection (mode=kill) at step 8" in log1
    assert "latest checkpoint step per rank [5, 5, 5] -> every rank resumes from step 5" in log1
    # the resumed run replays exactly what the uninterrupted run did
    ref = json.loads((smoke_run[0] / "metrics.json").read_text())
    for key in ("history", "param_checksum", "final_success", "num_mixes"):
        assert s[key] == ref[key], key
    for r, name in enumerate(ROBOTS):  # steps 6-7 of attempt 0 were dropped from the logs
        rel = f"rank{r}/logs/csv/scalars/{name}/loss.csv"
        assert (run / rel).read_text() == (smoke_run[0] / rel).read_text()


def _launch_plain(tmp: Path, *extra: str) -> list[subprocess.Popen]:
    """One process per rank without torchrun (RANK/WORLD_SIZE/MASTER_* set by hand)."""
    port, procs = free_port(), []
    for r in range(WORLD):
        env = {**child_env(), "RANK": str(r), "WORLD_SIZE": str(WORLD), "LOCAL_RANK": str(r),
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}
        out = open(tmp / f"out{r}.txt", "w")  # noqa: SIM115 - closed with the process
        procs.append(subprocess.Popen([sys.executable, RECIPE, *_smoke_args(tmp, *extra)],
                                      cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT))
        out.close()
    return procs


# mode=hang (a peer alive but silent; the others raise after dist.timeout_s) takes the
# same path; the mixer-level hung-peer case is tested in tests/consensus/test_distributed.py.
@pytest.mark.parametrize("mode, timeout_s", [("kill", 20.0)])
def test_dead_or_hung_peer_stops_the_others_within_timeout(tmp_path, mode, timeout_s):
    procs = _launch_plain(tmp_path, "total_steps=10", fault_args(1, 8, mode=mode),
                          f"dist.timeout_s={timeout_s}")
    end = time.monotonic() + 90 + timeout_s
    try:
        while time.monotonic() < end and any(p.poll() is None for p in (procs[0], procs[2])):
            time.sleep(0.1)
    finally:
        for p in procs:  # our own children only, by pid
            if p.poll() is None:
                p.kill()
            p.wait(10)
    codes = [p.returncode for p in procs]
    outs = [(tmp_path / f"out{r}.txt").read_text() for r in range(WORLD)]
    assert codes[0] == codes[2] == EXIT_PEER_FAILURE, (codes, outs[0][-3000:])
    run = tmp_path / "run"
    fault_line = next(ln for ln in (run / "rank1/train.log").read_text().splitlines()
                      if "fault injection" in ln)
    for r in (0, 2):
        log = (run / f"rank{r}/train.log").read_text()
        err = next(ln for ln in log.splitlines() if " ERROR " in ln)
        assert "a peer process died, hung or is unreachable" in err
        assert "Latest checkpoint of this rank" in log and "step_000005" in log
        assert "a peer process died" in outs[r]  # also on the console
        elapsed = (_log_time(err) - _log_time(fault_line)).total_seconds()
        assert elapsed < timeout_s + 2.0, elapsed
        if mode == "hang":
            assert elapsed > 0.8 * timeout_s, elapsed  # it waited for the timeout
        # the survivors' latest checkpoints are intact and load into a fresh agent
        ck = RunCheckpointer(run / f"rank{r}" / "checkpoints")
        assert ck.latest_step() == 5
        agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=32),
                              action_spec=Categorical(32 * 32), replay_capacity=50, batch_size=2)
        state = ck.load([agent])
        agent.load_state_dict(state["loop"]["agents"][0])
        assert state["step"] == 5 and len(agent.replay_buffer) == 5
    assert not (run / "metrics.json").exists()


def test_degraded_mode_survivors_rebuild_weights_and_finish(tmp_path):
    """dist.degraded=true: rank 2 dies at step 8; ranks 0 and 1 regroup and finish 10 steps."""
    procs = _launch_plain(tmp_path, "total_steps=10", fault_args(2, 8), "dist.degraded=true",
                          "dist.degraded_grace_s=1")
    try:
        for p in procs[:2]:
            p.wait(120)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(10)
    outs = [(tmp_path / f"out{r}.txt").read_text() for r in range(WORLD)]
    assert [p.returncode for p in procs] == [0, 0, -9], outs[0][-3000:]
    s = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert s["robots"] == ["real", "sim0"] and s["dropped"] == ["sim1"]
    assert s["num_mixes"] == 10 and {n: len(h) for n, h in s["history"].items()} == {
        "real": 10, "sim0": 10}
    for r in (0, 1):
        log = (tmp_path / "run" / f"rank{r}" / "train.log").read_text()
        assert "degraded mode at step 8: dropped rank(s) [2] (sim1); 2 survivors" in log
        assert "Metropolis weights rebuilt" in log
        rows = (tmp_path / "run" / f"rank{r}/logs/csv/scalars/{ROBOTS[r]}/loss.csv").read_text()
        assert len(rows.splitlines()) == 10

"""recipes/csar_distributed.py with 3 real processes on 127.0.0.1 (gloo): smoke, faults, restart;
the one-command launcher (launch.nproc) and every command of docs/distributed.md.

Real envs (2 x SimUR5Env + 1 RealUR5Env over simulated hardware), lite net, 32x32 heightmaps.
"""

from __future__ import annotations

import datetime
import io
import ipaddress
import json
import os
import re
import shlex
import socket
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import pytest
from torchrl.data import Categorical

from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.experiments.distributed_run import EXIT_PEER_FAILURE, rank_names
from csar_torchrl.experiments.launch import LAUNCHED_ENV, launch
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import AgentConfig, PixelDQNAgent, load_checkpoint
from tests._launch import REPO, child_env, free_port
from tests.recipes.faults import fault_args

RECIPE = str(REPO / "recipes" / "csar_distributed.py")
# 3 ranks per run: one distributed test at a time under pytest-xdist (Makefile: --dist loadgroup)
pytestmark = pytest.mark.xdist_group("distributed")
WORLD = 3
ROBOTS = ["real", "sim0", "sim1"]  # real_rank: 0


def _folders(tmp: Path, *extra: str) -> list[str]:
    return [f"run_dir={tmp / 'run'}", f"runs_root={tmp / 'runs'}", *extra]


def _smoke_args(tmp: Path, *extra: str) -> list[str]:
    return ["preset=smoke", *_folders(tmp, *extra)]


def _torchrun(tmp: Path, *extra: str, max_restarts: int = 0, timeout: float = 400):
    """docs/distributed.md's torchrun smoke command (with dist.allow_exposed_store=true: its
    store listens on every interface), plus a free port, restarts and the test's folders."""
    flags, overrides = _doc_smoke(torchrun=True)
    assert flags == {"nproc-per-node": str(WORLD), "master-addr": "127.0.0.1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", *(f"--{k}={v}" for k, v in flags.items()),
           f"--max-restarts={max_restarts}", f"--master-port={free_port()}",
           "--monitor-interval=0.2", RECIPE, *overrides, *_folders(tmp, *extra)]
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
    """One uninterrupted 12-step run (checkpoints at 5 and 10), shared by the tests below:
    docs/distributed.md's one-command launch (`python recipes/csar_distributed.py
    launch.nproc=3 preset=smoke`) plus the test's folders, with every TCP socket of its ranks
    sampled while it runs (``res.sockets``)."""
    tmp = tmp_path_factory.mktemp("smoke")
    flags, overrides = _doc_smoke(torchrun=False)
    assert flags == {} and overrides == [f"launch.nproc={WORLD}", "preset=smoke"]
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "recipes/csar_distributed.py", *overrides,
         *_folders(tmp, f"real_host={socket.gethostname()}", *pretrain_args)],
        cwd=REPO, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    res = types.SimpleNamespace(stdout="", sockets=set())
    reader = threading.Thread(target=lambda: setattr(res, "stdout", proc.stdout.read()))
    reader.start()
    try:
        end = time.monotonic() + 400
        while proc.poll() is None and time.monotonic() < end:
            if Path("/proc/self/task").exists():
                res.sockets.update(_rank_sockets(proc.pid))
            time.sleep(0.05)
    finally:
        if proc.poll() is None:  # our own child only, by pid
            proc.kill()
        proc.wait(10)
        reader.join(10)
    res.returncode = proc.returncode
    assert res.returncode == 0, res.stdout[-6000:]
    return tmp / "run", time.monotonic() - t0, res


def test_rank_names_and_real_rank_validation():
    assert rank_names(3, 0) == ROBOTS and rank_names(3, 2) == ["sim0", "sim1", "real"]
    with pytest.raises(ValueError, match="real_rank=3 but the job has 3 ranks"):
        rank_names(3, 3)


def test_smoke_run_writes_per_rank_checkpoints_and_logs(smoke_run):
    run, wall, res = smoke_run
    assert "[rank 0] distributed CSAR done: 3 ranks" in res.stdout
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
        assert state["loop"]["consensus"]["mixer"]["num_mixes"] == 10
        assert load_checkpoint(rd / "final.pt")["name"] == name
        mine = json.loads((rd / "metrics.json").read_text())
        assert mine["robot"] == name
        assert len(mine["loss"]) == len(mine["epsilon"]) == 12  # for plots/success.png
        assert f"drives {name}" in (rd / "train.log").read_text()
    print(f"smoke run: {wall:.1f} s wall")


def test_torchrun_restart_resumes_from_last_common_checkpoint(tmp_path, smoke_run,
                                                              pretrain_args):
    """Rank 1 SIGKILLs itself at step 8 (attempt 0); torchrun restarts all; resume at step 5.
    The uninterrupted reference ran under the one-command launcher: both launch the same run."""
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
        # the plotted loss / epsilon curves are whole: steps 1-5 came from the checkpoint
        mine, ref_mine = (json.loads((d / f"rank{r}/metrics.json").read_text())
                          for d in (run, smoke_run[0]))
        assert mine["loss"] == ref_mine["loss"] and mine["epsilon"] == ref_mine["epsilon"]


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
                              action_spec=Categorical(32 * 32),
                              config=AgentConfig(replay_capacity=50, batch_size=2))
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


# ------------------------------------------------------------------ the documented commands
DOC = REPO / "docs" / "distributed.md"


def _doc_commands() -> list[list[str]]:
    """Every shell command of docs/distributed.md's ```bash blocks, split as a shell does."""
    cmds, text = [], DOC.read_text()
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                cmds.append(shlex.split(line))
    return cmds


def _recipe_commands() -> list[tuple[dict[str, str], list[str]]]:
    """(torchrun flags, recipe overrides) of each documented recipe command."""
    out = []
    for cmd in _doc_commands():
        if "recipes/csar_distributed.py" not in cmd:
            assert "train.py" in cmd, cmd  # the user-script examples (docs: train.py)
            continue
        i = cmd.index("recipes/csar_distributed.py")
        assert cmd[:i] in (["python"], ["torchrun", *cmd[1:i]]), cmd
        flags = dict(a[2:].split("=", 1) for a in cmd[1:i]) if cmd[0] == "torchrun" else {}
        out.append((flags, cmd[i + 1:]))
    return out


def test_every_documented_command_composes_and_none_is_refused():
    """Each recipe command of the doc is a valid config, and none is one the recipe refuses:
    a loopback torchrun without dist.allow_exposed_store, or plain python without launch.nproc."""
    from hydra import compose, initialize_config_dir

    from csar_torchrl.experiments.config_validation import validate_recipe_config

    cmds = _recipe_commands()
    assert len(cmds) >= 6
    with initialize_config_dir(config_dir=str(REPO / "recipes/config/csar_distributed"),
                               version_base=None):
        for flags, overrides in cmds:
            cfg = compose("config", overrides=overrides)
            validate_recipe_config("csar_distributed", cfg)
            if flags:  # torchrun: one node's share, or all ranks on a loopback master
                loopback = flags.get("master-addr", "127.0.0.1") == "127.0.0.1"
                assert not loopback or cfg.dist.allow_exposed_store, (flags, overrides)
                assert not cfg.launch.nproc, (flags, overrides)
                if "nnodes" not in flags:
                    rank_names(int(flags["nproc-per-node"]), cfg.real_rank)
            else:
                assert cfg.launch.nproc, overrides
                rank_names(int(cfg.launch.nproc), cfg.real_rank)
    # the smoke commands run: the launch one in smoke_run, the torchrun one in _torchrun
    assert _doc_smoke(torchrun=True) and _doc_smoke(torchrun=False)


def _doc_smoke(*, torchrun: bool) -> tuple[dict[str, str], list[str]]:
    """The documented smoke command (fits this CPU) launched with torchrun or without."""
    (cmd,) = [(f, o) for f, o in _recipe_commands() if bool(f) == torchrun and "preset=smoke" in o]
    return cmd


def _rank_sockets(parent: int) -> list[tuple[str, str]]:
    """(local address, TCP state) of every TCP socket of ``parent``'s child processes."""
    pids = []
    for task in Path(f"/proc/{parent}/task").glob("*/children"):
        pids += [int(p) for p in task.read_text().split()]
    inodes = set()
    for pid in pids:
        for fd in Path(f"/proc/{pid}/fd").glob("*"):
            try:
                link = os.readlink(fd)
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    out = []
    for path, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        for line in Path(path).read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                raw = bytes.fromhex(f[1].split(":")[0])
                raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                addr = ipaddress.IPv6Address(raw) if v6 else ipaddress.IPv4Address(raw)
                addr = getattr(addr, "ipv4_mapped", None) or addr
                out.append((str(addr), f[3]))
    return out


def test_documented_one_command_launch_runs_on_loopback_only(smoke_run):
    """The ranks of `launch.nproc=3` (smoke_run): every TCP socket of theirs, listening or
    connected, is bound to 127.0.0.1; output prefixed by rank; one precision line per rank."""
    run, _, res = smoke_run
    assert {ln[:8] for ln in res.stdout.splitlines()} >= {"[rank 0]", "[rank 1]", "[rank 2]"}
    assert any(state == "0A" for _, state in res.sockets), res.sockets  # rank 0's store
    assert {addr for addr, _ in res.sockets} == {"127.0.0.1"}, res.sockets
    # precision: resolved once per rank and reported in its start line; the one
    # "precision='auto'" line is the sim pre-training's (one rank pre-trains, the others wait)
    assert res.stdout.count("precision='auto'") == 1
    for r in range(WORLD):
        assert (run / f"rank{r}/train.log").read_text().count("precision fp32") + (
            run / f"rank{r}/train.log").read_text().count("precision bf16") == 1


def _script(tmp: Path, body: str) -> str:
    path = tmp / "rank.py"
    path.write_text("import os, sys, time\nr = int(os.environ['RANK'])\n"
                    f"open(f'{tmp}/pid{{r}}', 'w').write(str(os.getpid()))\n" + body)
    return str(path)


def test_launcher_stops_the_others_when_one_rank_fails(tmp_path):
    script = _script(tmp_path, "print('up', flush=True)\n"
                               "if r == 1:\n    time.sleep(0.5); sys.exit(7)\ntime.sleep(60)\n")
    buf = io.StringIO()
    t0 = time.monotonic()
    code = launch([script], nproc=3, out=buf, grace_s=2.0)
    assert code == 7 and time.monotonic() - t0 < 10, buf.getvalue()
    assert "[launch] rank 1 exited with status 7: stopping the other ranks" in buf.getvalue()
    assert "[rank 0] up" in buf.getvalue() and "[rank 2] up" in buf.getvalue()
    for r in (0, 2):
        pid = int((tmp_path / f"pid{r}").read_text())
        assert not Path(f"/proc/{pid}").exists(), pid  # stopped and reaped


def test_launcher_keeps_survivors_when_asked_and_refuses_to_nest(tmp_path, monkeypatch):
    script = _script(tmp_path, "if r == 0:\n    sys.exit(5)\ntime.sleep(1.0)\nprint('done')\n")
    buf = io.StringIO()
    assert launch([script], nproc=2, out=buf, kill_on_failure=False) == 5
    assert "[rank 1] done" in buf.getvalue()
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv(LAUNCHED_ENV, "2")
    with pytest.raises(ValueError, match="a rank must not launch again"):
        launch([script], nproc=2)

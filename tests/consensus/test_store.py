"""Where the distributed store listens (real torchrun / TCPStore on loopback), and no pickles.

The listening sockets are read from /proc/net/tcp{,6}, not from the code's own idea of them.
"""

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from csar_torchrl.consensus import listening_addresses
from tests._launch import REPO, child_env, free_port
from tests._no_pickle import forbidden_attributes

WORKER = str(REPO / "tests" / "consensus" / "_store_worker.py")
pytestmark = [pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux procfs"),
              # real ranks: one distributed test at a time under xdist (Makefile: loadgroup)
              pytest.mark.xdist_group("distributed")]


def _env() -> dict[str, str]:
    return child_env(strip=("GLOO_", "NCCL_"), OMP_NUM_THREADS="1")


def _torchrun(tmp: Path, allow: bool, nproc: int = 2):
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc-per-node={nproc}",
           "--master-addr=127.0.0.1", f"--master-port={free_port()}", "--monitor-interval=0.2",
           WORKER, str(tmp), "1" if allow else "0"]
    return subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=180)


def _results(tmp: Path, world: int = 2) -> list[dict]:
    return [json.loads((tmp / f"rank{r}.json").read_text()) for r in range(world)]


def _check_exchange(results):
    for res in results:
        assert res["bytes"] == ["", "x"]
        assert res["shared"] == {"run_dir": "/tmp/a", "n": [1, 2.5, None]}
        assert res["running_mean"] == [0.5] * 4  # mixed in place over the tensor collectives
        assert res["disagreement"] < 1e-6 and res["checked_hello"] is True


def test_listening_addresses_reads_the_real_socket():
    with socket.socket() as lo, socket.socket(socket.AF_INET6) as anyv6:
        lo.bind(("127.0.0.1", 0))
        lo.listen()
        anyv6.bind(("::", 0))
        anyv6.listen()
        assert listening_addresses(lo.getsockname()[1]) == ["127.0.0.1"]
        assert listening_addresses(anyv6.getsockname()[1]) == ["::"]
    assert listening_addresses(free_port()) == []


def test_torchrun_store_on_all_interfaces_is_refused_with_the_fix(tmp_path):
    res = _torchrun(tmp_path, allow=False, nproc=1)
    assert res.returncode != 0
    err = res.stderr
    assert "torchrun's store listens on every interface" in err, err[-3000:]
    assert "although MASTER_ADDR=127.0.0.1 is loopback" in err
    assert "RANK=r WORLD_SIZE=M MASTER_ADDR=127.0.0.1 MASTER_PORT=P" in err
    assert "allow_exposed_store=True" in err
    assert not list(tmp_path.glob("rank*.json"))


def test_torchrun_store_accepted_explicitly_really_listens_on_all_interfaces(tmp_path):
    res = _torchrun(tmp_path, allow=True)
    assert res.returncode == 0, res.stderr[-3000:]
    results = _results(tmp_path)
    _check_exchange(results)
    # the premise of the refusal, read from the kernel: a wildcard listener on MASTER_PORT
    assert any(a in ("0.0.0.0", "::") for a in results[0]["listening"]), results[0]


def test_plain_launch_binds_the_store_to_loopback_only(tmp_path):
    port, procs = free_port(), []
    for r in range(2):
        env = {**_env(), "RANK": str(r), "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1",
               "MASTER_PORT": str(port)}
        procs.append(subprocess.Popen([sys.executable, WORKER, str(tmp_path), "0"], cwd=REPO,
                                      env=env, stderr=subprocess.PIPE, text=True))
    try:
        errs = [p.communicate(timeout=180)[1] for p in procs]
    finally:
        for p in procs:  # our own children only, by pid
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0, 0], errs
    results = _results(tmp_path)
    _check_exchange(results)
    assert results[0]["listening"] == ["127.0.0.1"]  # rank 0's store: loopback only


# the experiments/ modules that talk to peers: tests/experiments/test_distributed_rank.py
@pytest.mark.parametrize("path", ["csar_torchrl/consensus/distributed.py",
                                  "csar_torchrl/consensus/collectives.py",
                                  "csar_torchrl/consensus/process_group.py"])
def test_no_pickling_collectives_or_private_torch_apis(path):
    assert forbidden_attributes(REPO / path) == set()


def test_the_pickle_check_sees_a_pickling_call(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import torch.distributed as dist\ndist.broadcast_object_list([1])\n")
    assert forbidden_attributes(bad) == {"broadcast_object_list"}

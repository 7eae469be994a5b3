"""Distributed resume: each rank falls back from a bad LATEST / corrupted checkpoint the same way,
the ranks agree on the newest step they all hold (not step 0), and a changed config is refused."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
RECIPE = str(REPO / "recipes" / "csar_distributed.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(tmp: Path, *extra: str) -> tuple[int, str]:
    """Two ranks, one process each without torchrun (rank 0 binds the store to 127.0.0.1)."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("TORCHELASTIC_", "RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_"))}
    env["PYTHONPATH"] = f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
    port, procs = _free_port(), []
    args = [RECIPE, "preset=smoke", "pretrain.level=null", "total_steps=11",
            f"run_dir={tmp / 'run'}", f"runs_root={tmp / 'runs'}", *extra]
    for r in range(2):
        procs.append(subprocess.Popen(
            [sys.executable, *args], cwd=REPO, text=True, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env={**env, "RANK": str(r), "WORLD_SIZE": "2", "LOCAL_RANK": str(r),
                 "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}))
    outs = [p.communicate(timeout=240)[0] for p in procs]
    return max(abs(p.returncode) for p in procs), "\n".join(outs)


@pytest.mark.xdist_group("distributed")  # 2 ranks: one distributed test at a time under xdist
def test_each_rank_falls_back_and_all_resume_from_the_newest_common_step(tmp_path):
    rc, out = _launch(tmp_path)
    assert rc == 0, out[-6000:]
    run = tmp_path / "run"
    ref = json.loads((run / "metrics.json").read_text())
    for r in (0, 1):
        assert (run / f"rank{r}/checkpoints/LATEST").read_text() == "step_000010"
    # rank 1: LATEST is garbage (its step 10 is fine); rank 0: step 10's replay is corrupted
    (run / "rank1/checkpoints/LATEST").write_bytes(b"\x00\x13garbage")
    data = max((run / "rank0/checkpoints/step_000010/replay_0/storage").iterdir(),
               key=lambda p: p.stat().st_size)
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    data.write_bytes(bytes(raw))

    rc, out = _launch(tmp_path, "resume=true")
    assert rc == 0, out[-6000:]
    assert "falling back to" in out and "sha256" in out  # each rank says why
    s = json.loads((run / "metrics.json").read_text())
    # rank 0 holds 5 (10 is corrupt), rank 1 holds 10 and 5: everyone resumes from 5, not 0
    assert s["resumed_from"] == 5
    for key in ("history", "param_checksum", "final_success"):
        assert s[key] == ref[key], key

    # a resume that changes the experiment is refused on every rank, naming the key, as in the
    # single-process recipes; config.yaml is kept
    before = (run / "config.yaml").read_text()
    rc, out = _launch(tmp_path, "resume=true", "seed=3")
    assert rc != 0 and "seed: 0 in the run, 3 now" in out, out[-3000:]
    assert out.count("ValueError: rank 0 could not set up the run folder") == 2  # both ranks
    assert (run / "config.yaml").read_text() == before

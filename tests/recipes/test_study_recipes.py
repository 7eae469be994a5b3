"""A study recipe runs end to end (every recipe config and preset is validated in
tests/training/test_config_validation.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_ablate_topology_smoke_subprocess(tmp_path):
    sim, real = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"
    over = (f"csar_overrides=['env.sim._target_={sim}','+env.sim.cube_px=10',"
            f"'env.real._target_={real}','+env.real.cube_px=10',"
            f"'pretrain.cache_dir={tmp_path / 'pre'}','runs_root={tmp_path}']")
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run([sys.executable, str(REPO / "recipes" / "ablate_topology.py"),
                          "preset=smoke", f"out_dir={tmp_path}", over, "orders=[cta,atc]"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "star CTA" in out.stdout and "ring ATC" in out.stdout
    for ext in ("json", "csv", "png"):
        assert (tmp_path / f"csar_topology.{ext}").is_file()

"""A study end to end: a hydra multirun of recipes/csar.py (2 smoke jobs, a study config), its
report, and the sweep re-launched into the same folder (finished jobs skipped, an interrupted one
resumed). The study configs themselves are checked in tests/experiments/test_studies.py."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SIM, REAL = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"


def _multirun(tmp_path, *extra):
    args = [sys.executable, str(REPO / "recipes" / "csar.py"), "--multirun", "+study=num_sim",
            "preset=smoke", "num_sim=1,2", "seed=0", "pretrain.level=null",
            f"env.sim._target_={SIM}", "+env.sim.cube_px=10", f"env.real._target_={REAL}",
            "+env.real.cube_px=10", "+env.real.object_set=cubes", "frozen_eval.every=6",
            "frozen_eval.object_sets=[cubes]", "frozen_eval.num_scenes=2",
            "frozen_eval.picks_per_scene=3", f"runs_root={tmp_path}", *extra]
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_study_multirun_report_and_relaunch(tmp_path):
    stdout = _multirun(tmp_path)
    (sweep,) = (tmp_path / "studies" / "csar_num_sim").iterdir()
    jobs = [json.loads((sweep / k / "metrics.json").read_text()) for k in ("0", "1")]
    assert [j["num_sim"] for j in jobs] == [1, 2]  # job order: the sweep's order
    res = json.loads((sweep / "csar_num_sim.json").read_text())
    assert res["variant_order"] == ["1 sim + 1 real", "2 sim + 1 real"] and res["errors"] == []
    for label, job in zip(res["variant_order"], jobs, strict=True):
        agg = res["aggregate"][label]
        assert agg["final_success"]["mean"] == job["final_success"]["real"]
        assert agg["steps_to_threshold"] == [job["steps_to_threshold"]["real"]]
        frozen = job["frozen_eval"]  # the hook's own summary in the run's metrics.json
        assert agg["frozen_steps_to_threshold"]["real/cubes"]["per_seed"] == [
            frozen["steps_to_threshold"]["real"]["real/cubes"]]
        assert agg["frozen_final_success"]["real/cubes"]["mean"] == \
            frozen["final"]["real"]["real/cubes"]
        assert res["runs"][label][0]["param_checksum"] == job["param_checksum"]
    rows = list(csv.DictReader(open(sweep / "csar_num_sim.csv")))
    assert [(r["variant"], r["num_sim"], r["steps"]) for r in rows] == [
        ("1 sim + 1 real", "1", "12"), ("2 sim + 1 real", "2", "12")]
    assert (sweep / "csar_num_sim.png").stat().st_size > 1000
    assert (sweep / "csar_num_sim_frozen.png").stat().st_size > 1000  # frozen curve vs step
    assert "| variant |" in (sweep / "csar_num_sim.md").read_text()
    (contrast,) = res["contrasts"]  # 2 sim against the first variant, paired by seed
    assert (contrast["reference"], contrast["variant"]) == ("1 sim + 1 real", "2 sim + 1 real")
    assert contrast["frozen_steps_to_threshold"]["n"] == 1
    assert "frozen steps to 80 % real/cubes" in stdout and "2 sim + 1 real" in stdout

    # re-launched into its folder: job 0 (finished) is skipped, job 1 (killed after its last
    # checkpoint) resumes and ends as before
    stamp = (sweep / "0" / "metrics.json").stat().st_mtime_ns
    (sweep / "1" / "metrics.json").unlink()
    stdout = _multirun(tmp_path, f"hydra.sweep.dir={sweep}")
    assert stdout.count("finished run, skipped") == 1
    assert (sweep / "0" / "metrics.json").stat().st_mtime_ns == stamp
    again = json.loads((sweep / "1" / "metrics.json").read_text())
    assert again["param_checksum"] == jobs[1]["param_checksum"]
    assert again["history"] == jobs[1]["history"]

    # the report recipe on the same folder, one variant key chosen by hand
    spec = importlib.util.spec_from_file_location("study_report", REPO / "recipes" /
                                                  "study_report.py")
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    assert report.main([str(sweep), "--name", "by_hand", "--by", "num_sim", "--strict"]) == 0
    res = json.loads((sweep / "by_hand.json").read_text())
    assert res["variant_keys"] == ["num_sim"] and len(res["aggregate"]) == 2

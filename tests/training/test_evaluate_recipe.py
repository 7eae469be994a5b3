"""recipes/evaluate_policy.py end to end on a small run folder (smoke preset)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.training.test_evaluate import _fake_run

REPO = Path(__file__).resolve().parents[2]


def _evaluate(tmp_path, *overrides):
    """The recipe on a fake run folder (smoke preset): (process, its out_dir)."""
    run, _ = _fake_run(tmp_path)
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "evaluate_policy.py"), "preset=smoke",
         f"run_dir={run}", f"out_dir={out}", *overrides],
        cwd=tmp_path, capture_output=True, text=True, timeout=600)
    return proc, out


def test_evaluate_policy_recipe_smoke(tmp_path):
    proc, out = _evaluate(tmp_path, "object_sets=[cubes]", "d4_average=true",
                          "avoid_failed_radius=1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    written = json.loads((out / "eval.json").read_text())
    res = written["results"]
    assert written["config"]["d4_average"] is True and written["config"]["avoid_failed_radius"] == 1
    assert set(res) == {"real (run)", "random", "heuristic", "oracle"}
    assert all(row["sim/cubes"]["num_picks"] == 4 for row in res.values())
    assert res["oracle"]["sim/cubes"]["success"] == 1.0
    assert (out / "eval.png").stat().st_size > 1000
    assert "| policy | sim/cubes |" in (out / "eval.md").read_text()


def test_evaluate_policy_recipe_with_the_seal_filter_of_each_cell(tmp_path):
    proc, out = _evaluate(tmp_path, "object_sets=[cubes]", "baselines=[heuristic]",
                          "seal_rim_radius=cell", "seal_margin=0.002")
    assert proc.returncode == 0, proc.stderr[-2000:]
    written = json.loads((out / "eval.json").read_text())
    assert set(written["results"]) == {"real (run) + seal filter", "heuristic"}
    assert written["config"]["seal_margin"] == 0.002
    assert written["results"]["real (run) + seal filter"]["sim/cubes"]["num_picks"] == 4


def test_evaluate_policy_recipe_refuses_a_seal_radius_that_is_not_a_length(tmp_path):
    proc, _ = _evaluate(tmp_path, "seal_rim_radius=13mm")
    assert proc.returncode != 0
    assert "seal_rim_radius must be null, 'cell' or the cup's rim radius" in proc.stderr


def test_evaluate_policy_recipe_on_porous_cells(tmp_path):
    proc, out = _evaluate(tmp_path, "object_sets=[cubes]", "baselines=[oracle,heuristic]",
                          "porous_fraction=0.5", "num_scenes=6", "picks_per_scene=3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads((out / "eval.json").read_text())["results"]
    # the oracle knows which cubes are porous; the depth heuristic sees them as any other
    assert res["oracle"]["sim/cubes"]["success"] == 1.0
    heuristic = res["heuristic"]["sim/cubes"]
    assert heuristic["success"] < 1.0 and heuristic["retries"] > 0
    (tmp_path / "bad").mkdir()
    proc, _ = _evaluate(tmp_path / "bad", "porous_fraction=1.5")
    assert proc.returncode != 0
    assert "porous_fraction must be null or a number in [0, 1), got 1.5" in proc.stderr

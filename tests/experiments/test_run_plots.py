"""The run's plots people read: success.png panels and styles, eval.png bars at 0, legends;
the precision line once per run."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from csar_torchrl.experiments import plotting, train
from csar_torchrl.experiments.frozen_eval import FrozenEvalHook
from csar_torchrl.experiments.plotting import LEGEND_FONTSIZE, eval_table_figure, run_figure
from csar_torchrl.experiments.recipe_config import compose_recipe_config

REPO = Path(__file__).resolve().parents[2]
FAKE_SIM, FAKE_REAL = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"
ROBOTS = ["real", "sim0", "sim1"]


def _frozen(steps=(3, 6)):
    return {"real": [{"step": s, "cells": {"real/cubes": {"success": 0.25 * i,
                                                          "wilson95": [0.0, 0.5]}}}
                     for i, s in enumerate(steps)]}


def _legend_sizes(fig) -> list[float]:
    return [t.get_fontsize() for ax in fig.axes if ax.get_legend()
            for t in ax.get_legend().get_texts()]


def test_run_figure_has_every_panel_and_no_line_hides_another():
    same = [0.0, 0.0, 0.5, 0.5]  # every robot on the same values: all must stay visible
    fig = run_figure({n: same for n in ROBOTS},
                     loss={n: [None, 0.3, 0.2, 0.1] for n in ROBOTS},
                     epsilon={n: [0.5, 0.4, 0.3, 0.2] for n in ROBOTS}, frozen=_frozen(),
                     window=2, highlight="real")
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "windowed success", "TD loss (running mean)", "epsilon", "frozen greedy success"]
    success, loss, eps, frozen = fig.axes
    lines = {ln.get_label(): ln for ln in success.get_lines() if ln.get_label() in ROBOTS}
    assert set(lines) == set(ROBOTS)
    # the real robot's line is wide and under the others; the others differ in colour + style
    assert all(lines["real"].get_zorder() < lines[n].get_zorder() for n in ("sim0", "sim1"))
    assert lines["real"].get_alpha() < 1.0
    styles = {(ln.get_color(), ln.get_linestyle()) for ln in lines.values()}
    assert len(styles) == len(ROBOTS)
    assert len(loss.get_lines()) == len(ROBOTS)
    np.testing.assert_allclose(loss.get_lines()[1].get_ydata(), [np.nan, 0.3, 0.25, 0.15])
    assert [ln.get_label() for ln in eps.get_lines()] == ["all robots"]  # equal: drawn once
    # the frozen curve with its Wilson interval (error bars and a band) vs step
    assert frozen.collections and [t.get_text() for t in frozen.get_legend().get_texts()] == [
        "real on real/cubes"]
    assert min(_legend_sizes(fig)) >= LEGEND_FONTSIZE >= 9
    assert len(run_figure({"real": same}).axes) == 1  # only the panels given


def test_eval_table_bars_at_zero_show_and_the_legend_is_readable():
    fig = eval_table_figure({
        "csar": {"real/cubes": {"success": 0.8, "wilson95": [0.7, 0.9]}},
        "random": {"real/cubes": {"success": 0.0, "wilson95": [0.0, 0.05]}}})
    ax = fig.axes[0]
    assert min(_legend_sizes(fig)) >= 9
    markers = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert any(0.0 in ln.get_ydata() for ln in markers)  # a visible mark at a rate of 0
    assert {"0.00", "0.80"} <= {t.get_text() for t in ax.texts}
    assert ax.get_ylim()[0] < 0  # the mark at 0 is inside the axes


def test_train_logs_precision_once_and_plots_loss_epsilon_and_frozen(tmp_path, caplog,
                                                                     monkeypatch):
    cfg = compose_recipe_config(REPO / "recipes/config/csar", ["preset=smoke",
        f"env.sim._target_={FAKE_SIM}", "+env.sim.cube_px=10", f"env.real._target_={FAKE_REAL}",
        "+env.real.cube_px=10", "pretrain.level=null", "total_steps=6", "checkpoint.every=3",
        "num_sim=2", "logger.backend=none", "agent.precision=auto", f"runs_root={tmp_path}"])
    figs = []
    real_figure = plotting.run_figure
    monkeypatch.setattr(plotting, "run_figure",
                        lambda *a, **k: figs.append(real_figure(*a, **k)) or figs[-1])
    hook = FrozenEvalHook(cfg, run_dir=tmp_path / "run", every=3, total_steps=6,
                          robots=["real"], cells=["real"], object_sets=["cubes"], num_scenes=1,
                          picks_per_scene=2)
    with caplog.at_level(logging.INFO, logger="csar_torchrl.modules.precision"):
        s = train(cfg, strategy="sim_and_real", run_dir=tmp_path / "run", total_steps=6,
                  seed=0, eval_hook=hook)
    assert sum("precision='auto'" in r.getMessage() for r in caplog.records) == 1  # 3 agents
    assert Path(s["plot"]).stat().st_size > 1000
    (fig,) = figs
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "windowed success", "TD loss (running mean)", "epsilon", "frozen greedy success"]
    assert all(ln.get_xdata()[-1] == 6 for ln in fig.axes[1].get_lines())  # one value a step

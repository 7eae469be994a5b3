"""PNG plots of a run (success, loss, epsilon, frozen evaluation) and of studies (Fig. 4-6)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "LEGEND_FONTSIZE",
    "eval_table_figure",
    "plot_bars",
    "plot_frozen_vs_online",
    "plot_run",
    "plot_seed_curves",
    "run_figure",
    "save_figure",
]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


LEGEND_FONTSIZE = 9
_STYLES = ("-", "--", "-.", ":")


def _robot_styles(names: Sequence[str], highlight: str | None) -> dict[str, dict]:
    """One colour and linestyle per robot, the same in every panel; ``highlight`` drawn wide
    and light *under* the others, so that it never hides them."""
    styles = {}
    for k, name in enumerate(names):
        if name == highlight:
            styles[name] = {"color": "k", "ls": "-", "lw": 3.2, "alpha": 0.35, "zorder": 2}
        else:
            styles[name] = {"color": f"C{k % 10}", "ls": _STYLES[k % len(_STYLES)], "lw": 1.5,
                            "alpha": 0.95, "zorder": 3}
    return styles


def _running_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Mean of the finite values of the last ``window`` steps (NaN before the first one)."""
    out = np.full(y.shape, np.nan)
    for i in range(y.size):
        seg = y[max(0, i - window + 1): i + 1]
        seg = seg[np.isfinite(seg)]
        if seg.size:
            out[i] = seg.mean()
    return out


def _steps(y: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray([np.nan if v is None else v for v in y], dtype=float)
    return np.arange(1, y.size + 1), y


def run_figure(
    curves: Mapping[str, Sequence[float]],
    *,
    loss: Mapping[str, Sequence[float | None]] | None = None,
    epsilon: Mapping[str, Sequence[float | None]] | None = None,
    frozen: Mapping[str, Sequence[Mapping]] | None = None,
    threshold: float | None = 0.8,
    window: int = 20,
    title: str = "",
    highlight: str | None = "real",
):
    """The figure of :func:`plot_run`: one panel per quantity, stacked over the training step.

    Panels (each only when given): windowed success per robot; TD loss per robot (mean over
    the last ``window`` steps); exploration epsilon; frozen greedy success per evaluated robot
    and cell with its Wilson 95 % interval. Every robot keeps its colour and linestyle in every
    panel; ``highlight`` is drawn wide and light under the others, so no line hides another.

    Args:
        curves: robot name -> windowed success per step.

    Keyword Args:
        loss: robot name -> TD loss per step (``None`` / NaN: no update that step).
        epsilon: robot name -> exploration rate per step (curves equal for every robot are
            drawn once, as "all robots").
        frozen: robot name -> frozen evaluations ``[{"step": s, "cells": {cell: {"success": p,
            "wilson95": [lo, hi]}}}]`` (a ``FrozenEvalHook``'s history).
        threshold: horizontal dashed line in the success panels, ``None`` for none.
        window: steps of the loss's running mean.
        title: figure title.
        highlight: the main robot (the real one).

    Returns:
        A matplotlib ``Figure`` (Agg backend); its axes are labelled by their y-labels.

    Examples:
        >>> fig = run_figure({"real": [0.0, 0.5], "sim0": [0.5, 1.0]},
        ...                  loss={"real": [None, 0.2], "sim0": [0.3, 0.1]},
        ...                  epsilon={"real": [0.5, 0.4], "sim0": [0.5, 0.4]})
        >>> [ax.get_ylabel() for ax in fig.axes]
        ['windowed success', 'TD loss (running mean)', 'epsilon']
    """
    plt = _pyplot()
    names = list(curves)
    styles = _robot_styles(names, highlight)
    frozen = {r: h for r, h in (frozen or {}).items() if h}
    panels = ["success"] + (["loss"] if loss else []) + (["epsilon"] if epsilon else []) \
        + (["frozen"] if frozen else [])
    heights = {"success": 3.0, "loss": 2.2, "epsilon": 1.6, "frozen": 2.6}
    fig, axes = plt.subplots(len(panels), 1, sharex=True, dpi=110, squeeze=False,
                             figsize=(8.2, 0.6 + sum(heights[p] for p in panels)),
                             gridspec_kw={"height_ratios": [heights[p] for p in panels]})
    ax_of = dict(zip(panels, axes[:, 0], strict=True))

    def legend(ax, **kw):
        ax.legend(fontsize=LEGEND_FONTSIZE, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, frameon=False, **kw)

    ax = ax_of["success"]
    for name in names:
        ax.plot(*_steps(curves[name]), label=name, **styles[name])
    ax.set_ylabel("windowed success")
    ax.set_ylim(-0.03, 1.03)
    legend(ax, title="robot", title_fontsize=LEGEND_FONTSIZE)
    if loss:
        ax = ax_of["loss"]
        for name in names:
            if name in loss:
                x, y = _steps(loss[name])
                ax.plot(x, _running_mean(y, max(int(window), 1)), **styles[name])
        ax.set_ylabel("TD loss (running mean)")
        ax.text(0.01, 0.95, f"mean over the last {int(window)} steps", transform=ax.transAxes,
                va="top", fontsize=LEGEND_FONTSIZE, color="0.35")
    if epsilon:
        ax = ax_of["epsilon"]
        eps = {n: _steps(epsilon[n])[1] for n in names if n in epsilon}
        first = next(iter(eps.values()))
        if all(v.shape == first.shape and np.allclose(v, first, equal_nan=True)
               for v in eps.values()):
            ax.plot(np.arange(1, first.size + 1), first, color="k", lw=1.5, label="all robots")
            legend(ax)
        else:
            for name, y in eps.items():
                ax.plot(np.arange(1, y.size + 1), y, **styles[name])
        ax.set_ylabel("epsilon")
        ax.set_ylim(bottom=0.0)
    if frozen:
        ax = ax_of["frozen"]
        k = 0
        for robot, hist in frozen.items():
            for cell in dict.fromkeys(c for e in hist for c in e["cells"]):
                pts = [e for e in hist if cell in e["cells"]]
                x = np.array([e["step"] for e in pts], dtype=float)
                rate = np.array([e["cells"][cell]["success"] for e in pts], dtype=float)
                ci = np.array([e["cells"][cell]["wilson95"] for e in pts], dtype=float)
                color, marker = f"C{k % 10}", "osD^v"[k % 5]
                ax.fill_between(x, ci[:, 0], ci[:, 1], color=color, alpha=0.15, lw=0)
                ax.errorbar(x, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], color=color,
                            marker=marker, ms=4, capsize=3, lw=1.3, label=f"{robot} on {cell}")
                k += 1
        ax.set_ylabel("frozen greedy success")
        ax.set_ylim(-0.03, 1.03)
        legend(ax, title="Wilson 95 %", title_fontsize=LEGEND_FONTSIZE)
    for name, ax in ax_of.items():
        if threshold is not None and name in ("success", "frozen"):
            ax.axhline(threshold, color="k", ls="--", lw=0.8, zorder=1)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("training step")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Writes ``fig`` as ``path`` (its folder created), closes it, returns the path."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_run(
    curves: Mapping[str, Sequence[float]],
    path: str | os.PathLike,
    *,
    threshold: float | None = 0.8,
    title: str = "",
    highlight: str = "real",
    loss: Mapping[str, Sequence[float | None]] | None = None,
    epsilon: Mapping[str, Sequence[float | None]] | None = None,
    frozen: Mapping[str, Sequence[Mapping]] | None = None,
    window: int = 20,
) -> Path:
    """One run as a PNG: the panels of :func:`run_figure` (success, loss, epsilon, frozen).

    Args:
        curves: robot name -> windowed success per step.
        path: output PNG.

    Keyword Args:
        threshold: horizontal dashed line (the 80 % level), ``None`` for none.
        title: figure title.
        highlight: the main robot (the real one), drawn under the others.
        loss, epsilon, frozen, window: as in :func:`run_figure`.

    Examples:
        >>> import tempfile
        >>> p = plot_run({"real": [0.0, 0.5, 1.0]}, tempfile.mkdtemp() + "/run.png")
        >>> p.stat().st_size > 0
        True
    """
    return save_figure(run_figure(curves, loss=loss, epsilon=epsilon, frozen=frozen,
                            threshold=threshold, window=window, title=title,
                            highlight=highlight), path)


def plot_seed_curves(
    curves: Mapping[str, Sequence[Sequence[float]]],
    path: str | os.PathLike,
    *,
    threshold: float | None = 0.8,
    title: str = "",
    ylabel: str = "real-agent suction success (windowed)",
    steps: Sequence[int] | None = None,
) -> Path:
    """Several variants over seeds: mean line and min-max band (and +-1 std) per variant.

    Args:
        curves: variant label -> one windowed-success curve per seed (curves of unequal length
            are cut to the shortest).
        path: output PNG.

    Keyword Args:
        threshold: a dashed line at this success (None: none).
        title, ylabel: the plot's title and y label.
        steps: the training step of each curve point (default 1, 2, ...: one point a step;
            a frozen curve evaluated every 15 steps from step 0 passes 0, 15, 30, ...).

    Examples:
        >>> import tempfile
        >>> p = plot_seed_curves({"3 sim": [[0, 1], [0, 0.5]]}, tempfile.mkdtemp() + "/a.png")
        >>> p.suffix
        '.png'
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=110)
    for label, per_seed in curves.items():
        n = min(len(c) for c in per_seed)
        y = np.asarray([np.asarray(c, dtype=float)[:n] for c in per_seed])
        x = np.arange(1, n + 1) if steps is None else np.asarray(steps)[:n]
        mean, std = y.mean(0), y.std(0)
        (line,) = ax.plot(x, mean, lw=1.8, label=f"{label} (n={len(per_seed)})")
        ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.12, lw=0)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.22, lw=0)
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=0.8)
    ax.set_xlabel("real-agent training step")
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=LEGEND_FONTSIZE, loc="best")
    ax.set_title(title + "  (mean, +-1 std, min-max over seeds)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_bars(
    values: Mapping[str, Sequence[float]],
    path: str | os.PathLike,
    *,
    threshold: float | None = 0.8,
    title: str = "",
    ylabel: str = "greedy suction success",
) -> Path:
    """Bars of the mean (with min-max whiskers) of several values per label, e.g. per object set.

    Examples:
        >>> import tempfile
        >>> plot_bars({"cubes": [0.9, 0.8]}, tempfile.mkdtemp() + "/b.png").suffix
        '.png'
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4), dpi=110)
    labels = list(values)
    y = [np.asarray(values[k], dtype=float) for k in labels]
    means = [v.mean() for v in y]
    err = [[m - v.min() for m, v in zip(means, y, strict=True)],
           [v.max() - m for m, v in zip(means, y, strict=True)]]
    ax.bar(labels, means, yerr=err, capsize=4, color="tab:blue", alpha=0.8)
    for i, m in enumerate(means):
        ax.text(i, m + 0.02, f"{m:.2f}", ha="center", fontsize=8)
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=0.8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def eval_table_figure(table: Mapping[str, Mapping[str, Mapping[str, Any]]], *,
                      threshold: float = 0.8):
    """Grouped bars of an eval table (``frozen_eval.plot_eval_table``), Wilson 95 % bars.

    Every bar carries a marker at its rate and the rate written above it, so a rate of 0 (a
    bar of no height) still shows; the legend (one entry per policy) sits under the axes.

    Examples:
        >>> fig = eval_table_figure({"csar": {"real/cubes": {"success": 0.0,
        ...                                                  "wilson95": [0.0, 0.2]}}})
        >>> fig.axes[0].get_legend().get_texts()[0].get_fontsize() >= 9
        True
    """
    plt = _pyplot()
    cells = list(dict.fromkeys(c for row in table.values() for c in row))
    names = list(table)
    fig, ax = plt.subplots(figsize=(max(8, 1.6 * len(cells)), 4.8), dpi=110)
    width = 0.8 / max(len(names), 1)
    for k, name in enumerate(names):
        rate = np.array([table[name].get(c, {}).get("success", np.nan) for c in cells])
        ci = np.array([table[name].get(c, {}).get("wilson95", [np.nan, np.nan]) for c in cells])
        x = np.arange(len(cells)) + (k - (len(names) - 1) / 2) * width
        ax.bar(x, rate, width, yerr=[rate - ci[:, 0], ci[:, 1] - rate], capsize=2,
                      label=name, color=f"C{k % 10}", edgecolor="k", lw=0.5)
        ax.plot(x, rate, ls="none", marker="o", ms=6, mfc=f"C{k % 10}", mec="k", mew=0.8,
                zorder=4)  # a bar of height 0 still shows (coloured as its policy)
        for xi, r, hi in zip(x, rate, ci[:, 1], strict=True):
            if np.isfinite(r):
                ax.text(xi, (hi if np.isfinite(hi) else r) + 0.015, f"{r:.2f}", ha="center",
                        va="bottom", fontsize=7 if len(names) > 4 else 8, rotation=90)
    ax.axhline(threshold, color="k", ls="--", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xticks(np.arange(len(cells)), cells)
    ax.set(ylabel="frozen greedy success (Wilson 95 %)", ylim=(-0.04, 1.18))
    ax.legend(fontsize=LEGEND_FONTSIZE, ncol=min(len(names), 4), loc="upper center",
              bbox_to_anchor=(0.5, -0.1), frameon=False)
    fig.tight_layout()
    return fig


def plot_frozen_vs_online(history, curves, path: Path, *, threshold: float,
                           bands: Mapping[str, Any] | None = None) -> Path:
    """Online windowed success and the frozen greedy evaluations of each robot, one panel
    each (``bands``: robot -> the perfect-policy band under the same epsilon schedule)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(history), figsize=(6 * len(history), 4.8), dpi=110,
                             squeeze=False)
    for ax, (robot, hist) in zip(axes[0], history.items(), strict=True):
        y = np.asarray(curves[robot], dtype=float)
        band = (bands or {}).get(robot)
        if band is not None:  # where the epsilon schedule alone puts a perfect policy
            lo, hi = band
            ax.fill_between(np.arange(1, lo.size + 1), lo, hi, color="0.85", lw=0,
                            label="online: a perfect policy, same epsilon (10-90 %)")
        ax.plot(np.arange(1, y.size + 1), y, color="0.5", lw=1.2, label="online windowed")
        cells = list(hist[-1]["cells"]) if hist else []
        for cell in cells:
            points = [e for e in hist if cell in e["cells"]]  # end-only sets: one point
            steps = [e["step"] for e in points]
            rate = np.array([e["cells"][cell]["success"] for e in points])
            ci = np.array([e["cells"][cell]["wilson95"] for e in points])
            ax.errorbar(steps, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], marker="o",
                        capsize=3, label=f"frozen greedy {cell}")
        ax.axhline(threshold, color="k", ls="--", lw=0.8)
        ax.set(title=robot, xlabel="training step", ylabel="suction success", ylim=(-0.02, 1.02))
        ax.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                  frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path

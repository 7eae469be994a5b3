"""PNG plots of suction success against training step (the paper's Fig. 4-6 style)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["plot_bars", "plot_run", "plot_seed_curves"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(
    curves: Mapping[str, Sequence[float]],
    path: str | os.PathLike,
    *,
    threshold: float | None = 0.8,
    title: str = "",
    highlight: str = "real",
) -> Path:
    """One run: windowed success of every robot against its step.

    Args:
        curves: robot name -> windowed success per step.
        path: output PNG.

    Keyword Args:
        threshold: horizontal dashed line (the 80 % level), ``None`` for none.
        title: figure title.
        highlight: robot drawn thick (the real one).

    Examples:
        >>> import tempfile
        >>> p = plot_run({"real": [0.0, 0.5, 1.0]}, tempfile.mkdtemp() + "/run.png")
        >>> p.stat().st_size > 0
        True
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    for name, y in curves.items():
        y = np.asarray(y, dtype=float)
        ax.plot(
            np.arange(1, y.size + 1),
            y,
            label=name,
            lw=2.4 if name == highlight else 1.0,
            alpha=1.0 if name == highlight else 0.7,
        )
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=0.8)
    ax.set_xlabel("training step")
    ax.set_ylabel("suction success (windowed)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_seed_curves(
    curves: Mapping[str, Sequence[Sequence[float]]],
    path: str | os.PathLike,
    *,
    threshold: float | None = 0.8,
    title: str = "",
    ylabel: str = "real-agent suction success (windowed)",
) -> Path:
    """Several variants over seeds: mean line and min-max band (and +-1 std) per variant.

    Args:
        curves: variant label -> one windowed-success curve per seed (curves of unequal length
            are cut to the shortest).
        path: output PNG.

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
        x = np.arange(1, n + 1)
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
    ax.legend(fontsize=8, loc="lower right")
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

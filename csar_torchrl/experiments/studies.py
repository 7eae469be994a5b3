"""Multi-seed studies (the paper's experiments and the ablations): run, aggregate, plot.

A study is a list of variants (a label and a few config overrides of the ``csar`` recipe) times a
list of seeds. Every (variant, seed) is one :func:`~csar_torchrl.training.run_experiment` in
``<out_dir>/<variant>/seed<k>/``; a finished one (``metrics.json`` present) is skipped and an
interrupted one resumed, so a study can be stopped and restarted. The study writes
``<out_dir>/<name>.json`` (every run's summary + per-variant aggregates + the machine),
``<name>.csv`` (one row per run) and ``<name>.png`` (the real robot's windowed success against
step: mean, +-1 std and min-max over seeds).
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import platform
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.experiments.experiment import run_experiment
from csar_torchrl.experiments.plotting import plot_seed_curves
from csar_torchrl.experiments.run_dir import write_json
from csar_torchrl.training.metrics import windowed_success

__all__ = ["aggregate_runs", "compose_csar_config", "format_study", "machine_info", "run_study"]


def compose_csar_config(
    config_dir: str | os.PathLike, *, preset: str = "default", overrides: Sequence[str] = ()
) -> DictConfig:
    """The ``csar`` recipe's config (``config.yaml`` + ``preset/<preset>.yaml`` + overrides).

    Plain OmegaConf merging (no Hydra defaults machinery), so ablation recipes can build many
    variants of it from inside their own ``@hydra.main``. Overrides are ``key=value`` strings;
    a leading ``+`` is accepted and ignored.
    """
    config_dir = Path(config_dir)
    base = OmegaConf.load(config_dir / "config.yaml")
    for key in ("defaults", "hydra"):
        base.pop(key, None)
    preset_file = config_dir / "preset" / f"{preset}.yaml"
    if not preset_file.is_file():
        raise ValueError(
            f"no preset {preset!r} in {config_dir / 'preset'}; choose one of "
            f"{sorted(p.stem for p in (config_dir / 'preset').glob('*.yaml'))}."
        )
    cfg = OmegaConf.merge(base, OmegaConf.load(preset_file) or {})
    dotlist = [o[1:] if o.startswith("+") else o for o in overrides]
    return OmegaConf.merge(cfg, OmegaConf.from_dotlist(dotlist))


def machine_info() -> dict[str, Any]:
    """Platform, CPU model, cores and library versions (recorded in every results file)."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            m = re.search(r"model name\s*:\s*(.+)", f.read())
            cpu = m.group(1) if m else cpu
    except OSError:
        pass
    import torchrl

    return {"platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(),
            "torch": torch.__version__, "torchrl": torchrl.__version__,
            "python": platform.python_version(), "torch_threads": torch.get_num_threads()}


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "std": None, "min": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()),
            "max": float(a.max())}


def aggregate_runs(runs: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """Per-variant aggregates of run summaries: steps to threshold and final success of the
    main robot over seeds (a seed that never reaches the threshold counts as ``None`` and as
    its run length in ``steps_to_threshold_censored``)."""
    out = {}
    for label, summaries in runs.items():
        reached = [s["steps_to_threshold"][s["main"]] for s in summaries]
        hit = [r for r in reached if r is not None]
        censored = [r if r is not None else s["steps"]
                    for r, s in zip(reached, summaries, strict=True)]
        out[label] = {
            "seeds": [s["seed"] for s in summaries],
            "steps_to_threshold": reached,
            "reached": f"{len(hit)}/{len(reached)}",
            "steps_to_threshold_reached": _stats(hit),
            "steps_to_threshold_censored": _stats(censored),
            "final_success": _stats([s["final_success"][s["main"]] for s in summaries]),
            "mean_success": _stats([float(np.mean(s["history"][s["main"]])) for s in summaries]),
            "wall_time_s": _stats([s["wall_time_s"] for s in summaries]),
        }
    return out


def _run_one(config_dir, preset, overrides, seed, run_dir, recipe) -> dict[str, Any]:
    """One (variant, seed): reuse its metrics.json, resume it, or run it; errors are recorded."""
    metrics = run_dir / "metrics.json"
    if metrics.is_file():
        return json.loads(metrics.read_text())
    resume = (run_dir / "checkpoints" / "LATEST").is_file()
    cfg = compose_csar_config(config_dir, preset=preset, overrides=[
        *overrides, f"seed={seed}", f"run_dir={run_dir}", f"resume={str(resume).lower()}",
        f"overwrite={str(not resume).lower()}"])  # no checkpoint: an interrupted run starts anew
    try:
        return run_experiment(cfg, recipe=recipe)
    except RuntimeError as err:  # e.g. a pre-training level never reached, a robot fault
        print(f"run {run_dir} failed: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
        return {"error": f"{type(err).__name__}: {err}"}


def run_study(
    name: str,
    variants: Mapping[str, Sequence[str]],
    *,
    config_dir: str | os.PathLike,
    seeds: Sequence[int],
    out_dir: str | os.PathLike,
    preset: str = "default",
    overrides: Sequence[str] = (),
    title: str = "",
    recipe: str = "csar",
    runs_dir: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Runs every variant x seed, then writes ``<name>.json/.csv/.png`` into ``out_dir``.

    Args:
        name: file stem of the results.
        variants: label -> overrides of the csar config for that variant.

    Keyword Args:
        config_dir: ``recipes/config/csar``.
        seeds: the seeds of every variant.
        out_dir: where run folders and results go.
        preset: the csar preset every variant starts from.
        overrides: overrides applied to every variant (before the variant's own).
        title: plot title.
        recipe: run-folder recipe name.
        runs_dir: if given, run folders are ``<runs_dir>/<overrides>/seed<k>`` (named by the
            variant's overrides), so studies sharing a variant (e.g. 3 sim + 1 real at
            pre-training 0.5) share its runs; default ``<out_dir>/<label>/seed<k>``.

    Returns:
        The results dict written to ``<name>.json``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    jobs = []
    for label, var in variants.items():
        for seed in seeds:
            name_ = ",".join(sorted(var)) if runs_dir is not None else label
            run_dir = (Path(runs_dir) if runs_dir is not None else out_dir) / re.sub(
                r"[^A-Za-z0-9_.,=-]+", "_", name_) / f"seed{seed}"
            jobs.append((label, var, seed, run_dir))
    done: dict[Path, dict[str, Any]] = {}
    # two passes: first skip runs another process is running (its lock is held), then wait
    for blocking in (False, True):
        for _label, var, seed, run_dir in jobs:
            if run_dir in done:
                continue
            run_dir.parent.mkdir(parents=True, exist_ok=True)
            with open(run_dir.with_suffix(".lock"), "w") as lock:
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
                except BlockingIOError:
                    continue
                done[run_dir] = _run_one(config_dir, preset, [*overrides, *var], seed, run_dir,
                                         recipe)
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label in variants}
    errors = []
    for label, _, seed, run_dir in jobs:
        if "error" in done[run_dir]:
            errors.append({"variant": label, "seed": seed, "error": done[run_dir]["error"]})
        else:
            runs[label].append(done[run_dir])
    runs = {k: v for k, v in runs.items() if v}
    results = {
        "study": name,
        "variants": {label: list(v) for label, v in variants.items()},
        "variant_order": list(variants),  # (json keys are sorted)
        "seeds": list(seeds),
        "preset": preset,
        "overrides": list(overrides),
        "aggregate": aggregate_runs(runs),
        "runs": {label: [{k: v for k, v in s.items() if k != "history"} | {
            "real_success": s["history"][s["main"]]} for s in ss] for label, ss in runs.items()},
        "errors": errors,
        "machine": machine_info(),
        "study_wall_time_s": time.time() - t0,
    }
    write_json(out_dir / f"{name}.json", results)
    with open(out_dir / f"{name}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["variant", "seed", "strategy", "num_sim", "pretrain_level", "topology",
                    "order", "steps", "steps_to_threshold", "final_success", "mean_success",
                    "wall_time_s"])
        for label, ss in runs.items():
            for s in ss:
                main = s["main"]
                w.writerow([label, s["seed"], s["strategy"], s["num_sim"],
                            s.get("pretrained", {}).get("level", ""), s["topology"] or "",
                            s["order"] or "", s["steps"], s["steps_to_threshold"][main] or "",
                            f"{s['final_success'][main]:.4f}",
                            f"{np.mean(s['history'][main]):.4f}", f"{s['wall_time_s']:.1f}"])
    curves = {label: [windowed_success(s["history"][s["main"]], s["window"]) for s in ss]
              for label, ss in runs.items()}
    thr = next(iter(runs.values()))[0]["threshold"] if runs else 0.8
    plot_seed_curves(curves, out_dir / f"{name}.png", threshold=thr, title=title or name)
    return results


def format_study(results: Mapping[str, Any], *, markdown: bool = False) -> str:
    """A printable table: variant, seeds reaching the threshold, steps to it, final success.

    ``markdown=True`` gives a Markdown table (used for the README results tables).
    """
    head = ["variant", "seeds at 80 %", "steps to 80 % (mean +- std, reached seeds)",
            "steps to 80 % (per seed)", "final success", "mean success"]
    rows = []
    order = results.get("variant_order", list(results["aggregate"]))
    for label in [v for v in order if v in results["aggregate"]]:
        a = results["aggregate"][label]
        st = a["steps_to_threshold_reached"]
        steps = "-" if st["mean"] is None else f"{st['mean']:.0f} +- {st['std']:.0f}"
        per = ", ".join("-" if v is None else str(v) for v in a["steps_to_threshold"])
        fs, ms = a["final_success"], a["mean_success"]
        rows.append([label, a["reached"], steps, per, f"{fs['mean']:.2f} +- {fs['std']:.2f}",
                     f"{ms['mean']:.2f} +- {ms['std']:.2f}"])
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]
    return "\n".join("  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=True))
                     for r in [head, *rows])

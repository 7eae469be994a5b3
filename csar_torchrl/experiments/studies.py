"""Multi-seed studies (the paper's experiments and the ablations): hydra multiruns and their report.

A study is a hydra ``--multirun`` of the ordinary ``csar`` recipe: one job a (variant, seed), each
writing its normal run folder (``config.yaml``, ``metrics.json``, ``frozen_eval.json`` when
``frozen_eval.every > 0``, ...) under hydra's sweep folder ``<hydra.sweep.dir>/<job number>/``.
The ablations are configs of that recipe (``recipes/config/csar/study/<name>.yaml``: the sweep in
``hydra.sweeper.params``, the sweep folder, and a
:class:`~csar_torchrl.experiments.multirun.StudyReport` callback)::

    python recipes/csar.py --multirun +study=num_sim                 # 1/2/3/5/7 sim x 3 seeds
    python recipes/csar.py --multirun seed=0,1 num_sim=1,3           # any sweep of any key
    python recipes/study_report.py runs/csar/multirun-<timestamp>    # its report

:func:`study_report` reads the finished run folders, groups them by the swept keys (read from
hydra's ``multirun.yaml``, else the config keys whose values differ between the runs; ``seed`` is
the repetition) and writes ``<name>.json`` (every run's summary + per-variant aggregates + the
machine), ``<name>.csv`` (one row per run) and ``<name>.png`` (the main robot's windowed success
against step: mean, +-1 std and min-max over seeds). Where the runs evaluated their frozen
greedy policy, the headline is the real steps until it reaches the threshold (80 %), per
evaluated cell, beside the online windowed one.

Restart: re-launching a study with ``hydra.sweep.dir=<its folder>`` skips its finished jobs,
resumes those with a checkpoint and starts the others over
(:func:`~csar_torchrl.experiments.multirun.continue_multirun_job`; the
job folders must hold the same configs). Hydra has no lock across processes: two multiruns must
not share a sweep folder (split a sweep over processes by its values instead, and report the
folders together). The one cache shared by concurrent jobs, the sim pre-training, keeps its own
file lock (:func:`~csar_torchrl.experiments.experiment.ensure_pretrained`).
"""

from __future__ import annotations

import csv
import json
import os
import platform
import re
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from csar_torchrl.experiments.paired_stats import (
    CONTRAST_METRICS,
    paired_contrasts,
    variant_named,
)
from csar_torchrl.experiments.plotting import plot_seed_curves
from csar_torchrl.experiments.run_dir import (
    RESUME_OPERATIONAL,
    flatten_config,
    has_checkpoint,
    write_json,
)
from csar_torchrl.training.metrics import steps_to_frozen_threshold, windowed_success

__all__ = [
    "aggregate_runs",
    "format_study",
    "load_runs",
    "machine_info",
    "study_report",
    "swept_keys",
    "variant_label",
]

#: labels of the strategies in study tables
STRATEGY_LABELS = {"sim_to_real": "sim-to-real (real alone)", "sim_and_real": "sim-and-real (CSAR)",
                   "shared_replay": "shared replay (1 agent)", "sim_only": "sim only"}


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


# ----------------------------------------------------------------------------- reading runs
def _run_folders(root: Path) -> list[Path]:
    """``root`` if it is a run folder, else its sub-folders holding a run (job-number order)."""
    if (root / "config.yaml").is_file():
        return [root]
    subs = [p for p in root.iterdir() if p.is_dir() and (p / "config.yaml").is_file()]
    return sorted(subs, key=lambda p: (0, int(p.name), "") if p.name.isdigit() else (1, 0, p.name))


def _frozen(run_dir: Path, summary: Mapping[str, Any]) -> dict[str, Any] | None:
    """The main robot's frozen evaluations: steps to the threshold and final success per cell."""
    path = run_dir / "frozen_eval.json"
    if not path.is_file():
        return None
    data = json.loads(path.read_text())
    hist = data.get("history", {}).get(summary["main"])
    if not hist:
        return None
    threshold = float(data.get("threshold", summary["threshold"]))
    cells = list(hist[-1]["cells"])
    return {"robot": summary["main"], "every": data.get("every"), "threshold": threshold,
            "num_picks": data.get("num_picks"),
            # only for a curve: a cell evaluated at the end alone has no "steps to" (it would
            # read as the run length)
            "steps_to_threshold": {c: steps_to_frozen_threshold(hist, c, threshold=threshold)
                                   for c in cells
                                   if sum(c in e["cells"] for e in hist) > 1},
            "final_success": {c: hist[-1]["cells"][c]["success"] for c in cells},
            "auc": dict((data.get("auc") or {}).get(summary["main"]) or {}),
            "curves": {c: [[int(e["step"]), float(e["cells"][c]["success"])] for e in hist
                           if c in e["cells"]] for c in cells},
            "start": dict((data.get("start") or {}).get(summary["main"]) or {}),
            "steps": [int(e["step"]) for e in hist]}


def load_runs(dirs: Sequence[str | os.PathLike]) -> list[dict[str, Any]]:
    """Every run folder under ``dirs`` (run folders or hydra sweep folders).

    Returns:
        One dict a run: ``run_dir``, ``config`` (flattened ``config.yaml``), ``summary``
        (``metrics.json``, ``None`` for a failed or unfinished run) and ``frozen`` (from
        ``frozen_eval.json``, ``None`` without frozen evaluations).
    """
    runs = []
    for root in dirs:
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"no folder {root}")
        for run_dir in _run_folders(root):
            flat = flatten_config(OmegaConf.to_container(OmegaConf.load(run_dir / "config.yaml")))
            metrics = run_dir / "metrics.json"
            summary = json.loads(metrics.read_text()) if metrics.is_file() else None
            frozen = _frozen(run_dir, summary) if summary is not None else None
            runs.append({"run_dir": str(run_dir), "config": flat, "summary": summary,
                         "frozen": frozen})
    return runs


def swept_keys(sweep_dir: str | os.PathLike) -> list[str]:
    """The keys a hydra multirun swept, in sweep order (``hydra.sweeper.params``, then the
    command line's sweeps), from ``<sweep_dir>/multirun.yaml``; ``[]`` without that file."""
    path = Path(sweep_dir) / "multirun.yaml"
    if not path.is_file():
        return []
    from hydra.core.override_parser.overrides_parser import OverridesParser

    hydra_cfg = OmegaConf.load(path).hydra
    params = hydra_cfg.sweeper.get("params")
    params = OmegaConf.to_container(params, resolve=False) if params is not None else {}
    args = [f"{k}={v}" for k, v in params.items()]
    args += list(OmegaConf.to_container(hydra_cfg.overrides.task, resolve=False))
    keys: list[str] = []
    for ov in OverridesParser.create().parse_overrides(args):
        if ov.is_sweep_override() and ov.key_or_group not in keys:
            keys.append(ov.key_or_group)
    return keys


def _differing_keys(configs: Sequence[Mapping[str, Any]]) -> list[str]:
    keys = sorted(set().union(*configs)) if configs else []
    missing = object()
    return [k for k in keys if len({json.dumps(c.get(k, missing), default=str, sort_keys=True)
                                    for c in configs}) > 1]


def variant_label(values: Mapping[str, Any]) -> str:
    """A variant's label from its swept values (the labels of the paper's studies).

    Examples:
        >>> variant_label({"num_sim": 3})
        '3 sim + 1 real'
        >>> variant_label({"consensus.topology": "star", "consensus.order": "cta"})
        'star CTA'
        >>> variant_label({"pretrain.level": 0.5, "agent.lr": 0.001})
        'pre-trained to 0.5, agent.lr=0.001'
    """
    values = dict(values)
    parts = []
    if "consensus.topology" in values or "consensus.order" in values:
        topo, order = values.pop("consensus.topology", None), values.pop("consensus.order", None)
        parts.append(" ".join(str(v) for v in (topo, order.upper() if order else None) if v))
    for key, v in values.items():
        if key == "num_sim":
            parts.append(f"{v} sim + 1 real")
        elif key == "pretrain.level":
            parts.append("from scratch" if v is None else f"pre-trained to {float(v):g}")
        elif key == "strategy":
            parts.append(STRATEGY_LABELS.get(v, str(v)))
        else:
            parts.append(f"{key}={v}")
    return ", ".join(parts) or "all runs"


# ----------------------------------------------------------------------------- aggregates
def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "std": None, "min": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()),
            "max": float(a.max())}


def _steps_stats(reached: Sequence[int | None], lengths: Sequence[int]) -> dict[str, Any]:
    hit = [r for r in reached if r is not None]
    return {"per_seed": list(reached), "reached": f"{len(hit)}/{len(reached)}",
            "reached_stats": _stats(hit),
            "censored": _stats([r if r is not None else n
                                for r, n in zip(reached, lengths, strict=True)])}


def aggregate_runs(runs: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """Per-variant aggregates of run summaries: steps to threshold and final success of the
    main robot over seeds (a seed that never reaches the threshold counts as ``None`` and as
    its run length in ``steps_to_threshold_censored``).

    A summary with a ``frozen`` entry (see :func:`load_runs`) adds ``frozen_steps_to_threshold``
    (per evaluated cell: per seed, seeds reaching it, stats over those, censored stats) and
    ``frozen_final_success`` (per cell) over the seeds that have it.
    """
    out = {}
    for label, summaries in runs.items():
        reached = [s["steps_to_threshold"][s["main"]] for s in summaries]
        agg = _steps_stats(reached, [s["steps"] for s in summaries])
        out[label] = {
            "seeds": [s["seed"] for s in summaries],
            "steps_to_threshold": reached,
            "reached": agg["reached"],
            "steps_to_threshold_reached": agg["reached_stats"],
            "steps_to_threshold_censored": agg["censored"],
            "final_success": _stats([s["final_success"][s["main"]] for s in summaries]),
            "mean_success": _stats([float(np.mean(s["history"][s["main"]])) for s in summaries]),
            "wall_time_s": _stats([s["wall_time_s"] for s in summaries]),
        }
        frozen = [s for s in summaries if s.get("frozen")]
        if frozen:
            cells = list(dict.fromkeys(c for s in frozen
                                       for c in s["frozen"]["steps_to_threshold"]))
            out[label]["frozen_seeds"] = [s["seed"] for s in frozen]
            out[label]["frozen_steps_to_threshold"] = {
                c: _steps_stats([s["frozen"]["steps_to_threshold"].get(c) for s in frozen],
                                [s["steps"] for s in frozen]) for c in cells}
            finals = list(dict.fromkeys(c for s in frozen for c in s["frozen"]["final_success"]))
            out[label]["frozen_final_success"] = {
                c: _stats([s["frozen"]["final_success"][c] for s in frozen
                           if c in s["frozen"]["final_success"]]) for c in finals}
    return out


def study_report(
    dirs: Sequence[str | os.PathLike],
    *,
    name: str = "study",
    out_dir: str | os.PathLike | None = None,
    title: str = "",
    by: Sequence[str] | None = None,
    reference: str | None = None,
) -> dict[str, Any]:
    """Groups the run folders under ``dirs`` into variants and writes
    ``<name>.json/.csv/.md/.png``.

    Args:
        dirs: hydra sweep folders (``<hydra.sweep.dir>``) and/or run folders.

    Keyword Args:
        name: file stem of the results.
        out_dir: where the results go (default: the first of ``dirs``).
        title: plot title (default ``name``).
        by: the keys that make a variant (default: the keys the multiruns swept, from their
            ``multirun.yaml``, else the config keys whose values differ between the runs;
            ``seed`` and the operational keys are never variant keys).
        reference: the variant every other is contrasted with, paired by seed
            (:func:`~csar_torchrl.experiments.paired_stats.paired_contrasts`;
            default: the first variant).

    Returns:
        The results dict written to ``<name>.json``.

    Raises:
        FileNotFoundError: a folder is missing or holds no run.
    """
    t0 = time.time()
    runs = load_runs(dirs)
    if not runs:
        raise FileNotFoundError(f"no run folder (config.yaml) under {[str(d) for d in dirs]}")
    ignore = {"seed", *RESUME_OPERATIONAL}
    if by is None:
        swept = list(dict.fromkeys(k for d in dirs for k in swept_keys(d)))
        by = [k for k in swept if k not in ignore and any(k in r["config"] for r in runs)]
        if not swept:
            by = [k for k in _differing_keys([r["config"] for r in runs]) if k not in ignore]
    by = [str(k) for k in by]
    variants: dict[str, list[str]] = {}
    grouped: dict[str, list[dict[str, Any]]] = {}
    errors = []
    for run in runs:
        values = {k: run["config"].get(k) for k in by}
        label = variant_label(values)
        variants.setdefault(label, [f"{k}={v}" for k, v in values.items()])
        grouped.setdefault(label, [])
        if run["summary"] is None:
            why = "checkpoint, interrupted" if has_checkpoint(run["run_dir"]) else "no checkpoint"
            errors.append({"variant": label, "seed": run["config"].get("seed"),
                           "run_dir": run["run_dir"],
                           "error": f"no metrics.json (failed or unfinished; {why})"})
        else:
            grouped[label].append({**run["summary"], "run_dir": run["run_dir"],
                                   **({"frozen": run["frozen"]} if run["frozen"] else {})})
    grouped = {k: v for k, v in grouped.items() if v}
    common = {k: v for k, v in runs[0]["config"].items()
              if k not in by and k not in ignore and all(r["config"].get(k) == v for r in runs)}
    out_dir = Path(out_dir if out_dir is not None else dirs[0])
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {
        "study": name,
        "dirs": [str(d) for d in dirs],
        "variant_keys": by,
        "variants": variants,
        "variant_order": list(variants),  # (json keys are sorted)
        "seeds": sorted({r["config"].get("seed") for r in runs}, key=str),
        "num_runs": len(runs),
        "config": common,  # the config keys every run shares
        "aggregate": aggregate_runs(grouped),
        "contrasts": paired_contrasts(grouped, reference=variant_named(reference, variants)),
        "runs": {label: [{k: v for k, v in s.items() if k != "history"} | {
            "real_success": s["history"][s["main"]]} for s in ss] for label, ss in grouped.items()},
        "errors": errors,
        "machine": machine_info(),
        "runs_wall_time_s": float(sum(s["wall_time_s"] for ss in grouped.values() for s in ss)),
        "report_wall_time_s": time.time() - t0,
    }
    write_json(out_dir / f"{name}.json", results)
    _write_csv(out_dir / f"{name}.csv", grouped, common.get("pretrain.level"))
    (out_dir / f"{name}.md").write_text(f"# {title or name}\n\n"
                                        + format_study(results, markdown=True) + "\n")
    curves = {label: [windowed_success(s["history"][s["main"]], s["window"]) for s in ss]
              for label, ss in grouped.items()}
    thr = next(iter(grouped.values()))[0]["threshold"] if grouped else 0.8
    plot_seed_curves(curves, out_dir / f"{name}.png", threshold=thr, title=title or name)
    _plot_frozen_curves(grouped, out_dir / f"{name}_frozen.png", threshold=thr,
                        title=title or name)
    return results


def _plot_frozen_curves(grouped: Mapping[str, Sequence[Mapping[str, Any]]], path: Path, *,
                        threshold: float, title: str, cell: str = "real/cubes") -> Path | None:
    """The paper's figure: the main robot's frozen greedy success on ``cell`` against the
    real step, mean and bands over seeds per variant (``None`` without frozen curves)."""
    curves, steps = {}, None
    for label, ss in grouped.items():
        per_seed = [s["frozen"]["curves"][cell] for s in ss
                    if cell in (s.get("frozen") or {}).get("curves", {})]
        if not per_seed:
            continue
        n = min(len(c) for c in per_seed)
        these = [p[0] for p in per_seed[0][:n]]
        steps = these if steps is None or len(these) < len(steps) else steps
        curves[label] = [[p[1] for p in c[:n]] for c in per_seed]
    if not curves:
        return None
    return plot_seed_curves(curves, path, threshold=threshold, title=title, steps=steps,
                            ylabel=f"frozen greedy success, {cell}")


def _write_csv(path: Path, grouped: Mapping[str, Sequence[Mapping[str, Any]]],
               level: Any) -> None:
    cells = list(dict.fromkeys(c for ss in grouped.values() for s in ss if s.get("frozen")
                               for c in s["frozen"]["steps_to_threshold"]))
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["variant", "seed", "strategy", "num_sim", "pretrain_level", "topology",
                    "order", "steps", "steps_to_threshold", "final_success", "mean_success",
                    "wall_time_s", *(f"frozen_steps_to_threshold[{c}]" for c in cells),
                    *(f"frozen_final_success[{c}]" for c in cells), "run_dir"])
        for label, ss in grouped.items():
            for s in ss:
                main, fz = s["main"], s.get("frozen") or {}
                steps_fz = fz.get("steps_to_threshold", {})
                final_fz = fz.get("final_success", {})
                w.writerow([label, s["seed"], s["strategy"], s["num_sim"],
                            s.get("pretrained", {}).get("level", ""), s["topology"] or "",
                            s["order"] or "", s["steps"], s["steps_to_threshold"][main] or "",
                            f"{s['final_success'][main]:.4f}",
                            f"{np.mean(s['history'][main]):.4f}", f"{s['wall_time_s']:.1f}",
                            *("" if steps_fz.get(c) is None else steps_fz[c] for c in cells),
                            *("" if c not in final_fz else f"{final_fz[c]:.4f}" for c in cells),
                            s["run_dir"]])


def _steps_cell(agg: Mapping[str, Any]) -> str:
    st = agg["reached_stats"]
    steps = "-" if st["mean"] is None else f"{st['mean']:.0f} +- {st['std']:.0f}"
    return f"{steps} ({agg['reached']})"


def format_study(results: Mapping[str, Any], *, markdown: bool = False) -> str:
    """A printable table: variant, frozen steps to the threshold per evaluated cell (when the
    runs evaluated their frozen policy), seeds reaching the online threshold, steps to it, final
    and mean online success.

    ``markdown=True`` gives a Markdown table (used for the README results tables).
    """
    order = results.get("variant_order", list(results["aggregate"]))
    labels = [v for v in order if v in results["aggregate"]]
    cells = list(dict.fromkeys(c for v in labels for c in
                               results["aggregate"][v].get("frozen_steps_to_threshold", {})))
    finals = list(dict.fromkeys(c for v in labels for c in
                                results["aggregate"][v].get("frozen_final_success", {})))
    head = ["variant", *(f"frozen steps to 80 % {c} (reached seeds)" for c in cells),
            *(f"frozen final {c}" for c in finals),
            "seeds at 80 % (online)", "online steps to 80 % (mean +- std, reached seeds)",
            "online steps to 80 % (per seed)", "online final success", "online mean success"]
    rows = []
    for label in labels:
        a = results["aggregate"][label]
        st = a["steps_to_threshold_reached"]
        steps = "-" if st["mean"] is None else f"{st['mean']:.0f} +- {st['std']:.0f}"
        per = ", ".join("-" if v is None else str(v) for v in a["steps_to_threshold"])
        fz = a.get("frozen_steps_to_threshold", {})
        fs, ms = a["final_success"], a["mean_success"]
        ff = a.get("frozen_final_success", {})
        rows.append([label, *(_steps_cell(fz[c]) if c in fz else "n/a" for c in cells),
                     *(f"{ff[c]['mean']:.2f} +- {ff[c]['std']:.2f}"
                       if ff.get(c, {}).get("mean") is not None else "n/a" for c in finals),
                     a["reached"], steps, per, f"{fs['mean']:.2f} +- {fs['std']:.2f}",
                     f"{ms['mean']:.2f} +- {ms['std']:.2f}"])
    text = _table(head, rows, markdown=markdown)
    contrasts = format_contrasts(results.get("contrasts") or [], markdown=markdown)
    return text + ("\n\n" + contrasts if contrasts else "")


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], *, markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]
    return "\n".join("  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=True))
                     for r in [head, *rows])


def format_contrasts(contrasts: Sequence[Mapping[str, Any]], *, markdown: bool = False) -> str:
    """The paired contrasts of
    :func:`~csar_torchrl.experiments.paired_stats.paired_contrasts` as a table: per variant and
    metric the mean difference (variant - reference), its 95 % t CI, the exact sign-flip p, the
    seeds and the signs of the per-seed differences; empty without contrasts."""
    if not contrasts:
        return ""
    head = ["variant - reference", "metric (cell)", "n", "mean difference", "95 % CI",
            "p (exact sign flip)", "signs + / 0 / -"]
    rows = []
    for c in contrasts:
        for metric in CONTRAST_METRICS:
            m = c[metric]
            if not m["n"]:
                rows.append([f"{c['variant']} - {c['reference']}", f"{metric} ({m['cell']})",
                             "0", "-", "-", "-", "-"])
                continue
            ci = "-" if m["ci95"] is None else f"[{m['ci95'][0]:+.3g}, {m['ci95'][1]:+.3g}]"
            sg = m["signs"]
            rows.append([f"{c['variant']} - {c['reference']}", f"{metric} ({m['cell']})",
                         str(m["n"]), f"{m['diff_mean']:+.3g}", ci,
                         f"{m['p_sign_flip']:.3g} (min {m['min_p']:.3g})",
                         f"{sg['>0']} / {sg['=0']} / {sg['<0']}"])
    return _table(head, rows, markdown=markdown)

"""Running a strategy end to end from a recipe config: :func:`run_experiment`.

:func:`run_experiment` validates the config, picks the run folder, pre-trains (cached,
:func:`~csar_torchrl.experiments.pretrain.ensure_pretrained`) and then trains ``cfg.strategy``
(:func:`~csar_torchrl.experiments.single_run.train`, assembled by
:func:`~csar_torchrl.experiments.build.build_run`, where determinism and resume are described);
:func:`format_summary` prints its summary.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import torch
from omegaconf import DictConfig

from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.experiments.frozen_eval import make_eval_hook
from csar_torchrl.experiments.pretrain import ensure_pretrained
from csar_torchrl.experiments.run_dir import prepare_run_dir, resolve_run_dir, write_run_config
from csar_torchrl.experiments.single_run import train

__all__ = ["format_summary", "run_experiment"]


def run_experiment(cfg: DictConfig, *, recipe: str = "csar") -> dict[str, Any]:
    """Pre-training (cached) then ``cfg.strategy`` in a fresh or resumed run folder.

    ``cfg.pretrain.level: null`` skips pre-training (agents start from scratch); strategy
    ``sim_only`` runs pre-training itself as the run. Before any work the config is validated
    (:mod:`~csar_torchrl.experiments.config_validation`), the run folder chosen (``run_dir``, else
    hydra's output folder, else ``<runs_root>/<recipe>/<timestamp>``) and, on resume, the config
    compared with the run's ``config.yaml`` (see
    :func:`~csar_torchrl.experiments.run_dir.write_run_config`).

    Raises:
        csar_torchrl.experiments.config_rules.ConfigError: a bad config value or an unknown key.
        csar_torchrl.experiments.run_dir.RunDirError: ``run_dir`` holds another run and neither
            resume nor overwrite is set.
        csar_torchrl.experiments.run_dir.ConfigChangedError: resume with a changed config (not in
            ``resume_allow_changes``).
    """
    validate_recipe_config("csar", cfg)
    torch.set_num_threads(int(cfg.num_threads))
    resume = bool(cfg.resume)
    run_dir = prepare_run_dir(resolve_run_dir(cfg.run_dir, resume=resume), recipe=recipe,
                              resume=resume, root=cfg.runs_root,
                              overwrite=bool(cfg.get("overwrite", False)))
    write_run_config(run_dir, cfg, resume=resume, allow=cfg.get("resume_allow_changes") or ())
    init_state, extra = None, {}
    if cfg.strategy != "sim_only" and cfg.pretrain.level is not None:
        t0 = time.time()
        init_state, info = ensure_pretrained(cfg, float(cfg.pretrain.level))
        extra = {"pretrained": {**info, "wall_time_s": time.time() - t0}}
    levels = [float(lv) for lv in cfg.pretrain.levels] if cfg.strategy == "sim_only" else ()
    return train(cfg, strategy=cfg.strategy, run_dir=run_dir, total_steps=int(cfg.total_steps),
                 seed=int(cfg.seed), init_state=init_state, levels=levels, level_dir=run_dir,
                 resume=resume, extra_summary=extra,
                 eval_hook=make_eval_hook(cfg, run_dir))  # None unless frozen_eval.every


def format_summary(summary: Mapping[str, Any]) -> str:
    """A few printable lines: steps to threshold of the main robot, final success per robot."""
    main = summary["main"]
    s80 = summary["steps_to_threshold"][main]
    thr = int(round(100 * summary["threshold"]))
    lines = [
        f"strategy {summary['strategy']} ({summary['num_sim']} sim), seed {summary['seed']}, "
        f"{summary['steps']} steps, {summary['wall_time_s']:.0f} s",
        f"{main}: steps to {thr} % windowed success (window {summary['window']}): "
        + (str(s80) if s80 is not None else f"not reached in {summary['steps']} steps"),
        "final windowed success: "
        + ", ".join(f"{n} {v:.2f}" for n, v in summary["final_success"].items()),
    ]
    fz = summary.get("frozen_eval") or {}
    for robot, finals in (fz.get("final") or {}).items():
        for cell, final in finals.items():
            start = ((fz.get("start") or {}).get(robot) or {}).get(cell)
            hit = fz["steps_to_threshold"][robot].get(cell)
            auc = ((fz.get("auc") or {}).get(robot) or {}).get(cell)
            parts = [] if start is None else [f"start {start:.2f}"]
            if auc is not None:  # a curve: evaluated from step 0 to the end
                parts.append(f"first >= {thr} % at step {hit}" if hit is not None
                             else f"never >= {thr} %")
                parts.append(f"AUC {auc:.2f}")
            parts.append(f"final {final:.2f}")
            lines.append(f"frozen greedy {robot} on {cell}: " + ", ".join(parts))
    if "pretrained" in summary:
        p = summary["pretrained"]
        how = " (frozen greedy)" if p.get("measure") == "frozen" else ""
        lines.append(f"pre-trained to {p['level']:.2f}{how} in {p['step']} sim steps "
                     f"({p['cache']})")
    lines.append(f"plot: {summary['plot']}")
    lines.append(f"run folder: {summary['run_dir']}")
    return "\n".join(lines)

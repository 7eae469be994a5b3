"""Hydra multirun plumbing of a study: re-launched jobs, and the report when the sweep ends.

The study's report itself (reading run folders, grouping, tables, plots) is
:mod:`csar_torchrl.experiments.studies`.
"""

from __future__ import annotations

import json
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, open_dict

from csar_torchrl.experiments.run_dir import check_resume_config, has_checkpoint, hydra_output_dir
from csar_torchrl.experiments.studies import format_study, study_report

__all__ = ["StudyReport", "continue_multirun_job"]


def continue_multirun_job(cfg: DictConfig) -> tuple[DictConfig, dict[str, Any] | None]:
    """A ``--multirun`` job whose folder already holds a run: skip, resume or start it over.

    A study re-launched with ``hydra.sweep.dir=<its folder>`` finds its jobs' folders again
    (``<sweep dir>/<job number>``): a finished one (``metrics.json``) is skipped (its summary is
    returned), one with a checkpoint is resumed (``resume=true``), any other is started over
    (``overwrite=true``). Outside a multirun, with an explicit ``run_dir``, ``resume`` or
    ``overwrite``, or in a fresh folder, ``cfg`` is returned unchanged.

    Returns:
        ``(cfg, summary)``: the config to run (``summary`` is ``None``), or the finished run's
        summary (then nothing is to run).

    Raises:
        csar_torchrl.experiments.run_dir.ConfigChangedError: the folder holds a run of another
            config (e.g. another sweep re-launched into this sweep folder).
    """
    if (not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN
            or cfg.get("run_dir") is not None or cfg.get("resume") or cfg.get("overwrite")):
        return cfg, None
    out = hydra_output_dir()
    if out is None or not (out / "config.yaml").is_file():
        return cfg, None
    check_resume_config(out, cfg, allow=cfg.get("resume_allow_changes") or ())
    if (out / "metrics.json").is_file():
        print(f"{out}: finished run, skipped", flush=True)
        return cfg, json.loads((out / "metrics.json").read_text())
    cfg = cfg.copy()
    with open_dict(cfg):
        if has_checkpoint(out):
            cfg.resume = True
        else:
            cfg.overwrite = True
    return cfg, None


class StudyReport(Callback):
    """Hydra callback: writes the study report when a multirun has finished.

    Set in a study config (``recipes/config/csar/study/*.yaml``)::

        hydra:
          callbacks:
            study_report:
              _target_: csar_torchrl.experiments.multirun.StudyReport
              name: csar_num_sim
              title: "CSAR: number of sim agents"

    Hydra skips ``on_multirun_end`` when a job failed; then run
    ``python recipes/study_report.py <sweep dir>`` (the report lists the failed runs).

    Keyword Args:
        name: file stem of the results (``<sweep dir>/<name>.{json,csv,png}``).
        title: plot title.
        reference: the variant the others are contrasted with, paired by seed (default: the
            first variant).
    """

    def __init__(self, *, name: str = "study", title: str = "",
                 reference: str | None = None) -> None:
        self.name, self.title = str(name), str(title)
        self.reference = None if reference is None else str(reference)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        """Reports the sweep folder ``config.hydra.sweep.dir``."""
        results = study_report([config.hydra.sweep.dir], name=self.name, title=self.title,
                               reference=self.reference)
        print(format_study(results), flush=True)

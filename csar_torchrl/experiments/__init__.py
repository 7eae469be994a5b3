"""Experiments (the application): run folders, recipe configs, studies, plots, run checkpoints.

Builds on the library (:mod:`csar_torchrl.training` and below): :func:`train` and
:func:`run_experiment` run a strategy from a recipe config into a run folder, with the library's
:class:`~csar_torchrl.training.runner.Runner` (every run assembled by :func:`build_run`, the
cached pre-training in :mod:`~csar_torchrl.experiments.pretrain`);
:mod:`~csar_torchrl.experiments.studies` repeats them over seeds and variants;
:mod:`~csar_torchrl.experiments.distributed_run` is one ``torchrun`` rank. Nothing in the
library imports this package.
"""

from csar_torchrl.experiments.build import build_agents, build_envs, build_run, seed_everything
from csar_torchrl.experiments.experiment import format_summary, run_experiment
from csar_torchrl.experiments.plotting import plot_run, plot_seed_curves
from csar_torchrl.experiments.pretrain import ensure_pretrained, pretrain_key
from csar_torchrl.experiments.run_checkpoint import CheckpointFallbackWarning, RunCheckpointer
from csar_torchrl.experiments.run_dir import prepare_run_dir, write_json
from csar_torchrl.experiments.run_logger import RunLogger
from csar_torchrl.experiments.single_run import train

__all__ = [
    "build_agents",
    "build_envs",
    "build_run",
    "ensure_pretrained",
    "format_summary",
    "pretrain_key",
    "run_experiment",
    "seed_everything",
    "train",
    "plot_run",
    "plot_seed_curves",
    "RunCheckpointer",
    "CheckpointFallbackWarning",
    "RunLogger",
    "prepare_run_dir",
    "write_json",
]

"""Run folders and logging.

Every run gets one folder::

    runs/<recipe>/<YYYYmmdd-HHMMSS>/
        config.yaml        the resolved config
        logs/              TorchRL logger output (CSV by default: logs/csv/scalars/<name>.csv)
        plots/             PNG of windowed success vs step
        checkpoints/       step_XXXXXX/ folders + LATEST pointer (see run_checkpoint.py)
        metrics.json       the final summary (steps-to-80 %, final success per agent, ...)
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from torchrl.record.loggers import Logger, get_logger

from csar_torchrl.atomic_io import atomic_write

__all__ = ["RunLogger", "prepare_run_dir", "register_resolvers", "write_json"]


def register_resolvers() -> None:
    """OmegaConf resolvers used by the recipe configs: ``${div:a,b}`` = a / b."""
    if not OmegaConf.has_resolver("div"):
        OmegaConf.register_new_resolver("div", lambda a, b: float(a) / float(b))


register_resolvers()

LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "none")


def prepare_run_dir(
    run_dir: str | os.PathLike | None,
    *,
    recipe: str,
    resume: bool = False,
    root: str | os.PathLike = "runs",
) -> Path:
    """Returns the run folder, creating it (with ``logs/``, ``plots/``, ``checkpoints/``).

    Args:
        run_dir: an explicit folder, or ``None`` for ``<root>/<recipe>/<timestamp>`` (or, with
            ``resume``, the newest folder under ``<root>/<recipe>/`` that holds a checkpoint).

    Keyword Args:
        recipe: the recipe name (sub-folder of ``root``).
        resume: continue an existing run.
        root: parent of all run folders.

    Examples:
        >>> import tempfile
        >>> d = prepare_run_dir(None, recipe="csar", root=tempfile.mkdtemp())
        >>> sorted(p.name for p in d.iterdir())
        ['checkpoints', 'logs', 'plots']
    """
    base = Path(root) / recipe
    if run_dir is None and resume:
        candidates = sorted(
            (p for p in base.glob("*") if (p / "checkpoints" / "LATEST").is_file()),
            key=lambda p: p.stat().st_mtime,
        )
        if not candidates:
            raise FileNotFoundError(
                f"resume=true but no run under {base} has a checkpoint; start without "
                "resume=true, or pass run_dir=<folder of the run to continue>."
            )
        path = candidates[-1]
    elif run_dir is None:
        path = base / time.strftime("%Y%m%d-%H%M%S")
        k = 1
        while path.exists():
            path = base / f"{time.strftime('%Y%m%d-%H%M%S')}-{k}"
            k += 1
    else:
        path = Path(run_dir)
        if resume and not (path / "checkpoints" / "LATEST").is_file():
            raise FileNotFoundError(
                f"resume=true but {path} holds no checkpoints/LATEST; start without resume=true."
            )
    for sub in ("logs", "plots", "checkpoints"):
        (path / sub).mkdir(parents=True, exist_ok=True)
    return path


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Writes ``obj`` as indented JSON, atomically (temp file + rename)."""
    def write(f) -> None:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")

    path = atomic_write(path, write, binary=False)
    os.chmod(path, 0o644)  # mkstemp creates 0600; results files are meant to be shared
    return path


def _truncate_csv(folder: Path, max_step: int) -> None:
    """Drops CSV rows logged after ``max_step`` (the steps a resumed run will log again)."""
    for file in folder.rglob("*.csv"):
        with open(file, newline="") as f:
            rows = [r for r in csv.reader(f) if r and int(float(r[0])) <= max_step]
        with open(file, "w", newline="") as f:
            csv.writer(f).writerows(rows)


class RunLogger:
    """A TorchRL logger (``CSVLogger`` by default) in ``<run_dir>/logs``.

    Args:
        run_dir: the run folder.

    Keyword Args:
        backend: ``"csv"``, ``"tensorboard"``, ``"wandb"`` or ``"none"``.
        exp_name: experiment name (W&B run name; sub-folder for csv / tensorboard).
        resume_step: when resuming from a checkpoint at this step, CSV rows logged after it
            (by the killed run) are dropped first, so the logs match an uninterrupted run.
        wandb_kwargs: extra arguments for ``WandbLogger`` (project, entity, ...).

    Examples:
        >>> import tempfile
        >>> log = RunLogger(tempfile.mkdtemp(), backend="csv")
        >>> log.log({"real/success": 1.0}, step=1)
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        *,
        backend: str = "csv",
        exp_name: str = "csv",
        resume_step: int | None = None,
        wandb_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        if backend not in LOGGER_BACKENDS:
            raise ValueError(f"logger backend must be one of {LOGGER_BACKENDS}, got {backend!r}.")
        self.log_dir = Path(run_dir) / "logs"
        self.backend = backend
        if resume_step is not None and backend == "csv":
            _truncate_csv(self.log_dir / exp_name, resume_step)
        self.logger: Logger | None = None
        if backend != "none":
            kwargs = {}
            if backend == "wandb":
                kwargs["wandb_kwargs"] = dict(wandb_kwargs or {})
            self.logger = get_logger(backend, str(self.log_dir), exp_name, **kwargs)

    def log(self, scalars: Mapping[str, float], step: int) -> None:
        """Logs every scalar of ``scalars`` at ``step``."""
        if self.logger is None:
            return
        for name, value in scalars.items():
            self.logger.log_scalar(name, float(value), step=step)

    def log_hparams(self, cfg: Mapping[str, Any]) -> None:
        if self.logger is not None:
            self.logger.log_hparams(cfg)

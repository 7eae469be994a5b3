"""The run's logger: a TorchRL logger in ``<run_dir>/logs``, resumable without duplicate rows.

:class:`RunLogger` wraps TorchRL's ``CSVLogger`` (default), ``TensorboardLogger`` or
``WandbLogger``; on resume it first drops the CSV rows the killed run logged after the checkpoint
(each file rewritten atomically), and outside a resume it refuses a folder that already holds CSV
logs. :func:`logger_from_config` builds one from a recipe's ``logger`` section and logs the
flattened config as hyper-parameters.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from torchrl.record.loggers import Logger, get_logger

from csar_torchrl.atomic_io import atomic_write
from csar_torchrl.experiments.run_dir import RunDirError, flatten_config

__all__ = ["LOGGER_BACKENDS", "RunLogger", "logger_from_config"]

LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "none")


def _truncate_csv(folder: Path, max_step: int) -> None:
    """Drops CSV rows logged after ``max_step`` (the steps a resumed run will log again).

    Each file is rewritten atomically: a kill during the rewrite leaves the old rows.
    """
    for file in folder.rglob("*.csv"):
        with open(file, newline="") as f:
            rows = [r for r in csv.reader(f) if r and int(float(r[0])) <= max_step]
        buf = io.StringIO()
        csv.writer(buf).writerows(rows)
        text = buf.getvalue()

        def write(f, text: str = text) -> None:
            f.write(text)

        mode = file.stat().st_mode & 0o777
        atomic_write(file, write, binary=False)
        os.chmod(file, mode)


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
        elif resume_step is None and backend == "csv":
            old = sorted((self.log_dir / exp_name).rglob("*.csv"))
            if old:
                raise RunDirError(
                    f"{self.log_dir / exp_name} already holds CSV logs ({old[0].name}, ...) and "
                    "this is not a resume: appending would duplicate their rows. Fix: resume "
                    "from the run's checkpoint, or use a fresh run folder."
                )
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

    def log_hparams(self, cfg: Mapping[str, Any] | DictConfig) -> None:
        """Logs the config as hyper-parameters (flattened: ``{"agent.lr": 1e-3, ...}``)."""
        if self.logger is not None:
            self.logger.log_hparams(_hparams(cfg))


def _hparams(cfg: Mapping[str, Any] | DictConfig) -> dict[str, Any]:
    """Flat hyper-parameters with scalar values (lists and nulls as strings)."""
    return {k: v if isinstance(v, (int, float, str, bool)) else str(v)
            for k, v in flatten_config(cfg).items()}


def logger_from_config(
    run_dir: str | os.PathLike,
    logger_cfg: Mapping[str, Any] | DictConfig,
    *,
    hparams: Mapping[str, Any] | DictConfig | None = None,
    resume_step: int | None = None,
) -> RunLogger:
    """A :class:`RunLogger` from a recipe's ``logger`` section, with the config logged.

    ``logger.backend``, ``exp_name``; for W&B also ``project_name``, ``group_name`` and ``mode``
    (``online`` | ``offline`` | ``disabled``), passed to ``wandb.init`` with the flattened config
    as its ``config``. ``hparams`` (the run's config) is logged with ``log_hparams``.

    Examples:
        >>> import tempfile
        >>> log = logger_from_config(tempfile.mkdtemp(), {"backend": "csv", "exp_name": "csv"},
        ...                          hparams={"agent": {"lr": 0.001}})
        >>> sorted(p.name for p in (log.log_dir / "csv" / "texts").iterdir())
        ['hparams0.txt']
    """
    get = logger_cfg.get
    backend = str(get("backend", "csv"))
    wandb_kwargs = None
    if backend == "wandb":
        wandb_kwargs = {"project": get("project_name"), "group": get("group_name"),
                        "mode": get("mode", "online"),
                        "config": _hparams(hparams) if hparams is not None else None}
        wandb_kwargs = {k: v for k, v in wandb_kwargs.items() if v is not None}
    log = RunLogger(run_dir, backend=backend, exp_name=str(get("exp_name", "csv")),
                    resume_step=resume_step, wandb_kwargs=wandb_kwargs)
    if hparams is not None:
        log.log_hparams(hparams)
    return log

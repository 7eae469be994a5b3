"""Run folders: where a run goes, what it may reuse, its config on resume, its JSON files.

Every run gets one folder (``run_dir``; else hydra's output folder ``hydra.run.dir``, whose
default in the recipes is ``runs/<recipe>/<YYYYmmdd-HHMMSS>``)::

    <run folder>/
        config.yaml        the resolved config (kept as it is on resume, see below)
        logs/              TorchRL logger output (CSV by default: logs/csv/scalars/<name>.csv)
        plots/             PNG of windowed success vs step
        checkpoints/       step_XXXXXX/ folders + LATEST pointer (see run_checkpoint.py)
        metrics.json       the final summary (steps-to-80 %, final success per agent, ...)

A folder that already holds a run is never reused silently: without ``resume=true`` it is
refused (``overwrite=true`` deletes the old run's outputs first), so CSV rows are never
duplicated. On resume the config must equal the run's ``config.yaml`` except for operational
keys (``resume``, ``total_steps``, ``progress``, ...); other differences are refused, naming each
key, unless listed in ``resume_allow_changes`` (then the old file is kept as
``config.prev-<k>.yaml``).

The run's logger (``logs/``) is :mod:`csar_torchrl.experiments.run_logger`.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.atomic_io import atomic_write

__all__ = [
    "ConfigChangedError",
    "RunDirError",
    "check_resume_config",
    "flatten_config",
    "has_checkpoint",
    "hydra_output_dir",
    "prepare_run_dir",
    "register_resolvers",
    "resolve_run_dir",
    "write_json",
    "write_run_config",
]

RUN_OUTPUTS = ("config.yaml", "metrics.json", "final.pt", "logs", "plots", "checkpoints")
# keys that may differ on resume without changing the experiment that is replayed
RESUME_OPERATIONAL = ("resume", "resume_allow_changes", "overwrite", "progress", "num_threads",
                      "run_dir", "runs_root", "total_steps", "logger.mode")
# options added after runs were written, at the value that leaves a run as it was: a run
# folder whose config.yaml predates one resumes with it at this value (and only at it)
RESUME_ADDED_DEFAULTS = {
    "agent.explore_local_fraction": 0.0,
    "agent.explore_local_sigma": 1.5,
    "agent.dense_reward_weight": 0.0,
    "real_agent": {},
    "pretrain.env_sim": {},
    "pretrain.net": {},
    "pretrain.net.refine_width": 0,
    "pretrain.window": None,
    "net.refine_width": 0,
}
#: keys renamed after runs were written: old dotted key -> the new key and its values. A run
#: folder whose config.yaml has an old key is refused on resume with the new key named (never
#: read as the new one behind the user's back)
RESUME_RENAMED = {"checkpoint.reset_envs": "checkpoint.env_resync (rebuild | reseed | never; "
                                           "'none' is now 'never')"}


class RunDirError(ValueError):
    """A run folder cannot be used as asked (it holds another run, or nothing to resume)."""


class ConfigChangedError(ValueError):
    """``resume=true`` with a config that differs from the run's ``config.yaml``."""


def register_resolvers() -> None:
    """OmegaConf resolvers used by the recipe configs.

    ``${div:a,b}`` = a / b; ``${mod:a,b}`` = the integer ``a mod b`` (``pretrain.seed:
    ${mod:${seed},3}``: three pre-training seeds shared by a study's seeds); ``${if_null:a,b}``
    = ``b`` when ``a`` is null, else ``a`` (the recipes' ``hydra.run.dir:
    ${if_null:${run_dir},runs/<recipe>/${now:...}}``).
    """
    if not OmegaConf.has_resolver("div"):
        OmegaConf.register_new_resolver("div", lambda a, b: float(a) / float(b))
    if not OmegaConf.has_resolver("mod"):
        OmegaConf.register_new_resolver("mod", lambda a, b: int(a) % int(b))
    if not OmegaConf.has_resolver("if_null"):
        OmegaConf.register_new_resolver("if_null", lambda a, b: b if a is None else a)


register_resolvers()

def has_checkpoint(path: str | os.PathLike) -> bool:
    """Whether the run folder ``path`` holds a checkpoint to resume (a LATEST or a step folder)."""
    ck = Path(path) / "checkpoints"
    return (ck / "LATEST").is_file() or any(p.is_dir() for p in ck.glob("step_*"))


def _run_outputs(path: Path) -> list[str]:
    """The outputs of an earlier run found in ``path`` (non-empty folders, files)."""
    found = []
    for name in RUN_OUTPUTS:
        p = path / name
        if p.is_file() or (p.is_dir() and any(p.rglob("*"))):
            found.append(name + ("/" if p.is_dir() else ""))
    return found


def hydra_output_dir() -> Path | None:
    """Hydra's output folder of the running job (``hydra.run.dir``), or ``None`` outside one."""
    if not HydraConfig.initialized():
        return None
    out = HydraConfig.get().runtime.get("output_dir")
    return Path(out) if out else None


def resolve_run_dir(run_dir: str | os.PathLike | None, *, resume: bool = False) -> Path | None:
    """``run_dir`` if given, else hydra's output folder (when running under hydra), else None.

    With ``resume=true`` and no ``run_dir``, a fresh hydra folder (holding no checkpoint) is not
    the run to continue: ``None`` is returned (the newest run is searched for) and the empty
    folder hydra made is removed.
    """
    if run_dir is not None:
        return Path(run_dir)
    out = hydra_output_dir()
    if out is None or not resume or has_checkpoint(out):
        return out
    try:
        out.rmdir()  # only if empty
    except OSError:
        pass
    return None


def prepare_run_dir(
    run_dir: str | os.PathLike | None,
    *,
    recipe: str,
    resume: bool = False,
    root: str | os.PathLike = "runs",
    overwrite: bool = False,
    marker: str | None = None,
    subdirs: Sequence[str] = ("logs", "plots", "checkpoints"),
) -> Path:
    """Returns the run folder, creating it (with ``subdirs``: ``logs/``, ``plots/``, ...).

    Args:
        run_dir: an explicit folder, or ``None`` for ``<root>/<recipe>/<timestamp>`` (or, with
            ``resume``, the newest folder under ``<root>/<recipe>/`` that holds a checkpoint).

    Keyword Args:
        recipe: the recipe name (sub-folder of ``root``).
        resume: continue an existing run.
        root: parent of all run folders.
        overwrite: without ``resume``, delete the outputs of a run already in ``run_dir``
            (config, logs, plots, checkpoints, metrics) instead of refusing the folder.
        marker: a file that marks a folder as a run to resume (default: a checkpoint in
            ``checkpoints/``; the distributed runs use ``dist_run.json``, their checkpoints
            being per rank).
        subdirs: the sub-folders created.

    Raises:
        RunDirError: ``run_dir`` holds another run and neither ``resume`` nor ``overwrite`` is
            set (it would mix two runs and append duplicate CSV rows).
        FileNotFoundError: ``resume`` but nothing to resume.

    Examples:
        >>> import tempfile
        >>> d = prepare_run_dir(None, recipe="csar", root=tempfile.mkdtemp())
        >>> sorted(p.name for p in d.iterdir())
        ['checkpoints', 'logs', 'plots']
    """
    base = Path(root) / recipe

    def resumable(p: Path) -> bool:
        return (p / marker).is_file() if marker is not None else has_checkpoint(p)

    what = marker if marker is not None else "checkpoints/LATEST"
    if run_dir is None and resume:
        candidates = sorted(
            (p for p in base.glob("*") if resumable(p)),
            key=lambda p: p.stat().st_mtime,
        )
        if not candidates:
            raise FileNotFoundError(
                f"resume=true but no run under {base} has a {what}; start without "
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
        if resume and not resumable(path):
            raise FileNotFoundError(
                f"resume=true but {path} holds no {what}; start without resume=true."
            )
        if not resume:
            found = _run_outputs(path)
            if found and not overwrite:
                raise RunDirError(
                    f"run_dir {path} already holds a run ({', '.join(found)}); reusing it "
                    "without resume would mix two runs and append duplicate CSV rows. Fix: "
                    "resume=true to continue it, overwrite=true to delete its outputs and start "
                    "over, or another run_dir."
                )
            for name in found:
                target = path / name.rstrip("/")
                shutil.rmtree(target) if target.is_dir() else target.unlink()
    path.mkdir(parents=True, exist_ok=True)
    for sub in subdirs:
        (path / sub).mkdir(parents=True, exist_ok=True)
    return path


def flatten_config(cfg: Mapping[str, Any] | DictConfig, prefix: str = "") -> dict[str, Any]:
    """``{"agent.lr": 1e-3, ...}``: dotted keys of a (resolved) nested config; lists stay lists.

    Examples:
        >>> flatten_config({"a": {"b": 1, "c": [1, 2]}, "d": None})
        {'a.b': 1, 'a.c': [1, 2], 'd': None}
    """
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    out: dict[str, Any] = {}
    for key, value in cfg.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten_config(value, path + "."))
        else:
            out[path] = value
    return out


def _changed(old: Mapping[str, Any], new: Mapping[str, Any],
             ignore: Iterable[str]) -> dict[str, tuple[Any, Any]]:
    ignore = tuple(ignore)
    missing = object()
    a, b = flatten_config(old), flatten_config(new)
    diff = {}
    for key in sorted(set(a) | set(b)):
        if any(key == k or key.startswith(k + ".") for k in ignore):
            continue
        va, vb = a.get(key, missing), b.get(key, missing)
        if va is missing and key in RESUME_ADDED_DEFAULTS and vb == RESUME_ADDED_DEFAULTS[key]:
            continue
        if va != vb:
            diff[key] = (va, vb)
    return diff


#: a saved run config is a few kB
MAX_SAVED_CONFIG_BYTES = 1 << 20


def _load_saved_config(path: Path) -> dict[str, Any]:
    """The run's saved ``config.yaml``, or :class:`RunDirError` saying why it cannot be read."""
    size = path.stat().st_size
    if size > MAX_SAVED_CONFIG_BYTES:
        raise RunDirError(f"{path} is {size} bytes, more than a saved config can be; the run "
                          "folder is corrupted: start a new run_dir (or restore config.yaml).")
    try:
        old = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    except Exception as err:  # noqa: BLE001 - yaml, omegaconf and recursion errors alike
        why = " ".join(str(err).split())[:120]  # parser messages span lines
        raise RunDirError(f"{path} cannot be read as the run's config ({type(err).__name__}: "
                          f"{why}); the run folder is corrupted: start a new run_dir "
                          "(or restore config.yaml).") from err
    if not isinstance(old, dict):
        raise RunDirError(f"{path} is not a config mapping; start a new run_dir.")
    return old


def check_resume_config(
    run_dir: str | os.PathLike,
    cfg: Mapping[str, Any] | DictConfig,
    *,
    allow: Iterable[str] = (),
    operational: Iterable[str] = RESUME_OPERATIONAL,
) -> dict[str, tuple[Any, Any]]:
    """Compares ``cfg`` with ``run_dir/config.yaml``; returns the allowed differences.

    Keyword Args:
        allow: keys (or sections) that may differ (``resume_allow_changes``).
        operational: keys that never matter to the replayed experiment.

    Raises:
        ConfigChangedError: naming every other key that differs, with both values and the fix.
    """
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        return {}
    old = _load_saved_config(path)
    flat = flatten_config(old)
    for key, now in RESUME_RENAMED.items():
        if key in flat:
            raise ConfigChangedError(
                f"{path} has {key}={flat[key]!r}, a key renamed since the run was written: it "
                f"is now {now}. Fix: rename it in that file (with its value) and resume, or "
                "start a new run_dir.")
    new = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    allow = [str(k) for k in allow]
    diff = _changed(old, new, operational)
    refused = {k: v for k, v in diff.items()
               if not any(k == a or k.startswith(a + ".") for a in allow)}
    if refused:
        def show(v):
            return "(absent)" if not isinstance(v, (str, int, float, bool, list, type(None))) \
                else repr(v)
        lines = [f"{k}: {show(a)} in the run, {show(b)} now" for k, (a, b) in refused.items()]
        keys = ",".join(refused)
        raise ConfigChangedError(
            f"resume=true with a config that differs from the run's {path}:\n  "
            + "\n  ".join(lines)
            + "\nA resumed run replays the same experiment. Fix: drop these overrides, or "
            f"allow them explicitly with resume_allow_changes=[{keys}], or start a new run_dir."
        )
    return diff


def write_run_config(
    run_dir: str | os.PathLike,
    cfg: Mapping[str, Any] | DictConfig,
    *,
    resume: bool = False,
    allow: Iterable[str] = (),
    operational: Iterable[str] = RESUME_OPERATIONAL,
) -> Path:
    """Writes ``run_dir/config.yaml`` (resolved, atomically); on resume checks it first.

    On resume the file is left as it is unless allowed keys changed; then the old one is kept
    as ``config.prev-<k>.yaml`` and the new one written.

    Raises:
        ConfigChangedError: see :func:`check_resume_config`.
    """
    run_dir = Path(run_dir)
    path = run_dir / "config.yaml"
    text = OmegaConf.to_yaml(OmegaConf.create(
        OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)))
    if resume and path.is_file():
        if not check_resume_config(run_dir, cfg, allow=allow, operational=operational):
            return path
        k = 1
        while (run_dir / f"config.prev-{k}.yaml").exists():
            k += 1
        shutil.copy2(path, run_dir / f"config.prev-{k}.yaml")
    atomic_write(path, lambda f: f.write(text), binary=False)
    os.chmod(path, 0o644)  # mkstemp creates 0600
    return path


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Writes ``obj`` as indented JSON, atomically (temp file + rename)."""
    def write(f) -> None:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")

    path = atomic_write(path, write, binary=False)
    os.chmod(path, 0o644)  # mkstemp creates 0600; results files are meant to be shared
    return path

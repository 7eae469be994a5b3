"""The pre-training (``sim_only`` to a success level) and its cache, shared by every run.

:func:`ensure_pretrained` returns the agent state at a success level, from the cache or
pre-trained now: ``<pretrain.cache_dir>/<key>/level_0.50.pt``, where the key
(:func:`pretrain_key`) hashes :func:`pretrain_spec`, the fully resolved sections that make a
pre-training (the sim env, the net, the agent, the pre-training's own settings, the window and
the checkpoint period), each completed with its constructor's defaults, with the key's version
:data:`PRETRAIN_KEY_VERSION`. A setting left out and the same setting at its default are one
cache; any other change is another. A change of what the key covers bumps the version (every
cache is then computed once more).
"""

from __future__ import annotations

import fcntl
import hashlib
import inspect
import json
from pathlib import Path
from typing import Any

from hydra.utils import get_object
from omegaconf import DictConfig, OmegaConf, open_dict

from csar_torchrl.experiments.build import plain
from csar_torchrl.experiments.frozen_eval import make_eval_env
from csar_torchrl.experiments.run_dir import has_checkpoint, prepare_run_dir
from csar_torchrl.experiments.single_run import level_path, train
from csar_torchrl.modules import resolve_precision
from csar_torchrl.training.agent_config import AgentConfig
from csar_torchrl.training.checkpoint import load_checkpoint
from csar_torchrl.training.evaluate import evaluate_policy

__all__ = [
    "PRETRAIN_KEY_VERSION",
    "FrozenLevelMeasure",
    "ensure_pretrained",
    "pretrain_key",
    "pretrain_spec",
]

#: the version of :func:`pretrain_spec`'s layout (2: the fully resolved sections)
PRETRAIN_KEY_VERSION = 2
#: ``pretrain`` entries that do not change the pre-training: the level asked, the levels saved
#: on the way, the step budget, the cache's place (and the overrides merged into the sections)
_NOT_IN_KEY = ("level", "levels", "max_steps", "cache_dir", "agent", "env_sim", "net", "window")


def _with_defaults(section: dict[str, Any], target: Any, *, skip: tuple[str, ...] = ()
                   ) -> dict[str, Any]:
    """``section`` over the keyword defaults of ``target`` (a class, a function, a dotted
    ``_target_`` path, or ``None``: no defaults)."""
    if isinstance(target, str):
        target = get_object(target)
    fn = target.__init__ if isinstance(target, type) else target
    params = inspect.signature(fn).parameters if fn is not None else {}
    defaults = {n: p.default for n, p in params.items()
                if p.default is not p.empty and n not in skip}
    return json.loads(json.dumps({**defaults, **section}, default=str))  # tuples as lists


def pretrain_spec(cfg: DictConfig) -> dict[str, Any]:
    """What makes the pre-training of ``cfg``: its fully resolved sections, and the version.

    ``env_sim`` (``env.sim`` with ``pretrain.env_sim``), ``net`` (with ``pretrain.net``) and
    ``agent`` (with ``pretrain.agent``; ``precision`` resolved) over their constructors'
    defaults; ``pretrain`` (its seed and level measurement); the level's ``window`` and the
    ``checkpoint`` period and env resync mode (``checkpoint.env_resync``: the env resyncs at
    checkpoints are part of the trajectory).
    """
    pre = _pretraining_config(cfg)
    env = plain(pre.env.sim)
    net = plain(pre.net)
    agent = {**plain(pre.agent), **plain(pre.pretrain.agent or {})}
    agent["precision"] = resolve_precision(str(agent.get("precision", "auto")),
                                           agent.get("device", "cpu"), log=False)
    return {
        "version": PRETRAIN_KEY_VERSION,
        "env_sim": _with_defaults(env, env.get("_target_"), skip=("seed",)),
        "net": _with_defaults(net, net.get("_target_")),
        "agent": _with_defaults(agent, AgentConfig),
        "pretrain": {k: v for k, v in plain(pre.pretrain).items() if k not in _NOT_IN_KEY},
        "window": int(pre.metrics.window),
        "checkpoint": {"every": int(pre.checkpoint.every),
                       "env_resync": str(pre.checkpoint.get("env_resync", "rebuild"))},
    }


def pretrain_key(cfg: DictConfig) -> str:
    """The cache folder name of ``cfg``'s pre-training: a short hash of :func:`pretrain_spec`.

    Examples:
        >>> from pathlib import Path
        >>> from omegaconf import OmegaConf
        >>> import csar_torchrl
        >>> root = Path(csar_torchrl.__file__).parents[1] / "recipes" / "config" / "csar"
        >>> cfg = OmegaConf.load(root / "config.yaml")
        >>> pretrain_key(cfg) == pretrain_key(cfg.copy()) != pretrain_key(
        ...     OmegaConf.merge(cfg, {"pretrain": {"seed": 1}}))
        True
    """
    return _hash(pretrain_spec(cfg))


def _hash(spec: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:12]


_ABSENT = object()


def _changing(section: DictConfig, overrides: Any) -> dict[str, Any]:
    """The entries of ``overrides`` that change ``section`` (``None``: remove the key)."""
    current = plain(section)
    return {key: value for key, value in plain(overrides or {}).items()
            if (key in current if value is None else current.get(key, _ABSENT) != value)}


def _level_measure_config(cfg: DictConfig) -> dict[str, Any] | None:
    """``pretrain.frozen`` as plain data when levels are frozen greedy success, else None."""
    if str(cfg.pretrain.get("level_measure", "online")) != "frozen":
        return None
    fz = plain(cfg.pretrain.get("frozen") or {})
    return {"every": int(fz.get("every", 10)), "object_set": str(fz.get("object_set", "cubes")),
            "num_scenes": int(fz.get("num_scenes", 10)),
            "picks_per_scene": int(fz.get("picks_per_scene", 5)),
            "seed_stream": int(fz.get("seed_stream", 1))}


def _pretraining_config(cfg: DictConfig) -> DictConfig:
    """``cfg`` with ``pretrain.env_sim`` merged into ``env.sim`` (a pre-training on other
    scenes than the sim agents' CSAR phase) and ``pretrain.net`` into ``net`` (a start
    without the parts the CSAR net adds, e.g. ``refine_width: 0``); ``cfg`` itself when there
    is neither (and no ``pretrain.window``, which replaces ``metrics.window`` for the
    level the pre-training stops at). A ``null`` override removes the key, so the pre-training
    takes the env's or net's own default for it: with CSAR's ``+env.sim.seal=...``,
    ``+pretrain.env_sim.seal=null`` pre-trains with the sim's own cup, on the very cache a
    config without the key uses. Overrides that change nothing (a value the section already
    holds, a ``null`` for a key it lacks) are dropped: ``preset=smoke``'s
    ``pretrain.env_sim.object_set: cubes`` over ``env.sim.object_set: cubes`` is ``cfg``."""
    env_overrides = _changing(cfg.env.sim, cfg.pretrain.get("env_sim"))
    net_overrides = _changing(cfg.net, cfg.pretrain.get("net"))
    window = cfg.pretrain.get("window")
    if not env_overrides and not net_overrides and window is None:
        return cfg
    merged = OmegaConf.merge(cfg, {})
    with open_dict(merged):
        if window is not None:  # the level's window (part of the cache key through metrics)
            merged.metrics.window = int(window)
        for section, overrides in ((merged.env.sim, env_overrides), (merged.net, net_overrides)):
            for key, value in overrides.items():
                if value is None:
                    section.pop(key, None)
                else:
                    section[key] = value
    return merged


class FrozenLevelMeasure:
    """``measure(agent)``: the agent's frozen greedy success on held-out sim scenes, the
    success a pre-training level is measured by (``pretrain.level_measure: frozen``).

    The agent acts greedily with its online network (the one ``load_pretrained`` hands on)
    on ``num_scenes x picks_per_scene`` picks of the ``object_set`` cell of ``cfg.env.sim``,
    the same scenes at every call, from held-out seed stream ``seed_stream`` (1: a validation
    stream, apart from the frozen evaluations' stream 0).

    Args:
        cfg: the pre-training config (its ``env.sim`` section).

    Keyword Args:
        object_set, num_scenes, picks_per_scene, seed_stream: the cell and its picks.
    """

    def __init__(self, cfg, *, object_set: str = "cubes", num_scenes: int = 10,
                 picks_per_scene: int = 5, seed_stream: int = 1) -> None:
        self.cfg, self.object_set = cfg, str(object_set)
        self.num_scenes, self.picks_per_scene = int(num_scenes), int(picks_per_scene)
        self.seed_stream = int(seed_stream)
        self._env = None

    def __call__(self, agent: Any) -> float:
        if self._env is None:
            self._env = make_eval_env(self.cfg, "sim", self.object_set)
        return evaluate_policy(agent, self._env, num_scenes=self.num_scenes,
                               picks_per_scene=self.picks_per_scene,
                               seed_stream=self.seed_stream).success_rate

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


def ensure_pretrained(cfg: DictConfig, level: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The pre-trained agent state at success ``level``, from the cache or pre-trained now.

    Pre-training (``sim_only``, one sim agent, on ``env.sim`` with ``pretrain.env_sim``'s
    overrides) runs in ``<cfg.pretrain.cache_dir>/<key>/`` until
    the windowed sim success reaches ``level``, saving ``level_X.pt`` for every level of
    ``cfg.pretrain.levels`` it passes. A later request for a higher level resumes that run from
    its last checkpoint (replaying the same steps), so cached levels never depend on the order
    in which they were requested.

    Returns:
        (agent state, info with ``level``, ``step`` and the cache path).

    Raises:
        RuntimeError: the level was not reached within ``cfg.pretrain.max_steps``.
    """
    spec = pretrain_spec(cfg)
    cfg = _pretraining_config(cfg)
    cache = Path(cfg.pretrain.cache_dir) / _hash(spec)
    path = level_path(cache, level)
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache.with_suffix(".lock"), "w") as lock:
        # one pre-training per cache key at a time: the cache is shared by every job of a study
        # (and by studies running at once in other processes); hydra's multirun has no lock
        # across jobs or processes, so this file lock stays
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.is_file():
            resume = has_checkpoint(cache)  # else an unfinished one without a checkpoint: anew
            prepare_run_dir(cache, recipe="pretrain", resume=resume, overwrite=not resume)
            (cache / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(spec)))
            levels = sorted({float(lv) for lv in cfg.pretrain.levels if float(lv) <= level}
                            | {level})
            keep = OmegaConf.merge(cfg, {"checkpoint": {"clean_on_finish": False}})
            measure = _level_measure_config(cfg)
            frozen = None
            if measure is not None:
                frozen = FrozenLevelMeasure(cfg, object_set=measure["object_set"],
                                            num_scenes=measure["num_scenes"],
                                            picks_per_scene=measure["picks_per_scene"],
                                            seed_stream=measure["seed_stream"])
            summary = train(keep, strategy="sim_only", run_dir=cache,
                            total_steps=int(cfg.pretrain.max_steps),
                            seed=int(cfg.pretrain.seed), levels=levels, level_dir=cache,
                            level_measure=frozen,
                            level_every=measure["every"] if measure else 1,
                            agent_overrides=cfg.pretrain.agent, resume=resume)
            if not path.is_file():
                got = (f"frozen greedy success {max(r for _, r in summary['levels_measured']):.2f}"
                       " at best" if summary.get("levels_measured") else
                       f"final windowed success {summary['final_success']['sim0']:.2f}")
                raise RuntimeError(
                    f"sim pre-training did not reach success {level} within "
                    f"pretrain.max_steps={cfg.pretrain.max_steps} ({got}); raise "
                    "pretrain.max_steps or lower pretrain.level."
                )
    state = load_checkpoint(path)
    info = {"level": float(state["level"]), "step": int(state["step"]),
            "success_rate": float(state["success_rate"]),
            "measure": str(state.get("measure", "online")), "cache": str(cache)}
    return state["agent"], info



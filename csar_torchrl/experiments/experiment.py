"""Running a strategy end to end: build robots and agents from a config, train, log, checkpoint.

:func:`train` builds the robots, agents and mixer of a strategy and runs them with the one outer
loop, :class:`~csar_torchrl.training.runner.Runner` (one CSAR iteration per step, see
:mod:`csar_torchrl.training.csar`); :func:`run_experiment` adds the pre-training phase (cached)
in front of the ``sim_and_real`` / ``sim_to_real`` / ``shared_replay`` phase.

Determinism and resume. A PyBullet world cannot be saved, so at step 0 and at every checkpoint
boundary (``checkpoint.every`` steps) every env is rebuilt (``checkpoint.env_resync: rebuild``;
``reseed`` only calls ``set_seed``) with a seed derived from ``(seed, robot, step)`` and reset;
then the RNG states are captured and the checkpoint is written. An uninterrupted run does
exactly the same resets, so a run killed at any point and resumed from its last checkpoint
replays the same steps and ends with the same metrics. The checkpoint period is therefore part
of the experiment (it is in the pre-training cache key). On a physical robot use
``checkpoint.env_resync: never`` (no scene resets at checkpoints; resume is then approximate).
"""

from __future__ import annotations

import fcntl
import logging
import os
import random
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from csar_torchrl.experiments.plotting import plot_run
from csar_torchrl.experiments.run_checkpoint import RunCheckpointer
from csar_torchrl.experiments.run_dir import (
    has_checkpoint,
    prepare_run_dir,
    resolve_run_dir,
    write_json,
    write_run_config,
)
from csar_torchrl.experiments.run_logger import logger_from_config
from csar_torchrl.modules import resolve_precision
from csar_torchrl.training.checkpoint import (
    capture_rng_state,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)
from csar_torchrl.training.csar import CSARLoop, derive_seed
from csar_torchrl.training.metrics import SuccessTracker
from csar_torchrl.training.runner import (
    Disagreement,
    GroupRates,
    ProgressBar,
    Runner,
    instantiate_callbacks,
    param_checksum,
)
from csar_torchrl.training.strategies import (
    level_path,
    load_pretrained,
    make_topology,
    pretrain_key,
    robot_layout,
)

_log = logging.getLogger("csar_torchrl.training")

__all__ = [
    "make_env",
    "build_agents",
    "build_envs",
    "ensure_pretrained",
    "format_summary",
    "LevelSaver",
    "run_experiment",
    "seed_everything",
    "train",
]


def _plain(cfg: Any) -> Any:
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg


def seed_everything(seed: int) -> None:
    """Seeds python, numpy and torch."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def make_env(env_cfg: DictConfig, seed: int):
    """Instantiates one env config (``_target_`` + kwargs) with ``seed``."""
    return instantiate(env_cfg, seed=int(seed))


def build_envs(cfg: DictConfig, names: Sequence[str], *, seeds: Sequence[int] | None = None):
    """One env per robot: ``cfg.env.sim`` for ``sim*`` robots, ``cfg.env.real`` for ``real``."""
    seeds = list(range(len(names))) if seeds is None else list(seeds)
    return [make_env(cfg.env.real if n == "real" else cfg.env.sim, s)
            for n, s in zip(names, seeds, strict=True)]


def build_agents(cfg: DictConfig, action_spec, num: int, *, agent_overrides=None) -> list:
    """``num`` PixelDQNAgents, each with its own net (``cfg.net``), target, replay, optimizer."""
    from csar_torchrl.training.agent import AgentConfig, PixelDQNAgent

    config = AgentConfig(**{**_plain(cfg.agent), **dict(agent_overrides or {})})
    return [PixelDQNAgent(instantiate(cfg.net), action_spec=action_spec, config=config)
            for _ in range(num)]


def _recoverable_errors() -> tuple[type[BaseException], ...]:
    """Robot faults after which the loop rebuilds the env and retries the pick."""
    from csar_torchrl.envs.real.interfaces import HardwareError

    return (HardwareError,)


class LevelSaver:
    """``post_step`` op of ``sim_only`` pre-training: saves the agent at each success level.

    The first step the main robot's success reaches a level, the agent goes to
    ``level_dir/level_X.pt``; the run stops once every level is reached. The success is the
    windowed online success over a full window, or, with ``measure``, what ``measure(agent)``
    returns every ``every`` steps (the frozen greedy success on held-out scenes: a level that
    means what its name says); the global RNG states are restored around ``measure``, so the
    pre-training trajectory is the one it would be without measuring.
    """

    def __init__(self, levels: Sequence[float], *, level_dir: str | os.PathLike | None,
                 agent: Any, main: str, window: int,
                 reached: Mapping[str, int] | None = None,
                 measure: Callable[[Any], float] | None = None, every: int = 1,
                 measured: Sequence[Sequence[float]] | None = None) -> None:
        self.levels = sorted(float(lv) for lv in levels)
        self.level_dir, self.agent, self.main, self.window = level_dir, agent, main, int(window)
        self.reached: dict[str, int] = dict(reached or {})
        self.measure, self.every = measure, int(every)
        if self.every < 1:
            raise ValueError(f"the level measurement period must be >= 1 step, got {every}.")
        #: ``[step, success]`` of every measurement (frozen levels only)
        self.measured: list[list[float]] = [list(m) for m in measured or []]

    def _rate(self, step: int, tracker: Any) -> float | None:
        if self.measure is None:
            if tracker.steps(self.main) < self.window:
                return None
            return tracker.rate(self.main)
        if step % self.every:
            return None
        rng = capture_rng_state()
        try:
            rate = float(self.measure(self.agent))
        finally:
            restore_rng_state(rng)
        self.measured.append([int(step), rate])
        return rate

    def __call__(self, *, step: int, out: Any, runner: Any) -> bool:
        if not self.levels or all(f"{lv:.2f}" in self.reached for lv in self.levels):
            return bool(self.levels)
        rate = self._rate(step, runner.tracker)
        if rate is None:
            return False
        for lv in self.levels:
            key = f"{lv:.2f}"
            if key not in self.reached and rate >= lv:
                self.reached[key] = step
                save_checkpoint(level_path(self.level_dir, lv), {
                    "agent": self.agent.state_dict(), "level": lv, "step": step,
                    "success_rate": rate,
                    "measure": "online" if self.measure is None else "frozen"})
        return all(f"{lv:.2f}" in self.reached for lv in self.levels)

    def close(self) -> None:
        if hasattr(self.measure, "close"):
            self.measure.close()


def _eval_op(eval_hook: Any):
    """``step_log`` op over a frozen-eval hook called as ``eval_hook(step=, loop=, tracker=)``."""
    def op(*, step: int, out: Any, runner: Any) -> Mapping[str, float]:
        return eval_hook(step=step, loop=runner.loop, tracker=runner.tracker)
    return op


def train(
    cfg: DictConfig,
    *,
    strategy: str,
    run_dir: str | os.PathLike,
    total_steps: int,
    seed: int,
    init_state: Mapping[str, Any] | None = None,
    levels: Sequence[float] = (),
    level_dir: str | os.PathLike | None = None,
    level_measure: Callable[[Any], float] | None = None,
    level_every: int = 1,
    agent_overrides: Mapping[str, Any] | None = None,
    resume: bool = False,
    extra_summary: Mapping[str, Any] | None = None,
    eval_hook: Any | None = None,
) -> dict[str, Any]:
    """Trains ``strategy`` for ``total_steps`` iterations in ``run_dir``; returns the summary.

    Builds the robots, agents and mixer, then runs the
    :class:`~csar_torchrl.training.runner.Runner` with the ops of this strategy (group success
    rates, consensus disagreement, frozen eval, progress bar, level files) and those of
    ``cfg.callbacks``.

    Args:
        cfg: the recipe config (sections ``env``, ``net``, ``agent``, ``consensus``, ``metrics``,
            ``checkpoint``, ``logger``; keys ``num_sim``, ``parallel_envs``, ``progress``,
            optional ``callbacks``).

    Keyword Args:
        strategy: one of :data:`~csar_torchrl.training.strategies.STRATEGIES`.
        run_dir: the run folder (config, logs, plots, checkpoints, metrics.json).
        total_steps: iterations (= steps of the main robot).
        seed: the run's seed (torch / numpy / python and every env's reset seeds).
        init_state: a pre-trained agent state loaded into every agent before training.
        levels: ``sim_only`` pre-training: save the agent to ``level_dir/level_X.pt`` the first
            step the main robot's windowed success reaches each level; stop after the last one.
        level_dir: where level files go.
        level_measure: ``f(agent) -> success`` that replaces the windowed success for the
            levels (:func:`~csar_torchrl.experiments.frozen_eval.frozen_level_measure`: greedy
            on held-out sim scenes), called every ``level_every`` steps.
        level_every: the period of ``level_measure``, steps.
        agent_overrides: agent kwargs that replace ``cfg.agent`` entries.
        resume: continue from ``run_dir/checkpoints/LATEST``.
        extra_summary: merged into the summary (e.g. the pre-trained level used).
        eval_hook: called as ``eval_hook(step=, loop=, tracker=)`` after every iteration (and
            with ``step=0`` before the first one, in a run that starts at 0); the
            scalars it returns are logged (e.g. a
            :class:`~csar_torchrl.experiments.frozen_eval.FrozenEvalHook`: frozen greedy
            evaluation at checkpoints); its ``summary()`` goes into the run summary as
            ``frozen_eval``.
    """
    t0 = time.time()
    run_dir = Path(run_dir)
    layout = robot_layout(strategy, int(cfg.num_sim))
    window, threshold = int(cfg.metrics.window), float(cfg.metrics.threshold)
    seed_everything(seed)
    checkpointer = RunCheckpointer(run_dir / "checkpoints", keep=int(cfg.checkpoint.keep))
    # a bad LATEST falls back to the newest complete checkpoint (with a warning), never to 0
    resume_from = checkpointer.latest() if resume else None
    start = checkpointer.path_step(resume_from) if resume_from is not None else 0

    factories = [partial(make_env, cfg.env.real if n == "real" else cfg.env.sim)
                 for n in layout.names]
    envs = [f(derive_seed(seed, i, start)) for i, f in enumerate(factories)]
    # the real robot's agent may differ (cfg.real_agent: e.g. its own exploration); an agent
    # shared with sim robots (shared_replay) is not the real robot's alone
    real_overrides = _plain(cfg.get("real_agent") or {})
    drives = [{n for n, a in zip(layout.names, layout.agent_of_env, strict=True) if a == i}
              for i in range(layout.num_agents)]
    # precision "auto" is resolved (and logged) once per run, not once per agent
    shared = {**_plain(cfg.agent), **(agent_overrides or {})}
    shared = {**(agent_overrides or {}), "precision": resolve_precision(
        str(shared.get("precision", "auto")), shared.get("device", "cpu"))}
    agents = [build_agents(cfg, envs[0].action_spec, 1, agent_overrides={
        **shared, **(real_overrides if robots == {"real"} else {})})[0]
        for robots in drives]
    if init_state is not None:
        for agent in agents:
            load_pretrained(agent, init_state)
    mixer, topology = None, None
    if layout.mixes:
        from csar_torchrl.consensus import ConsensusMixer

        topology = make_topology(cfg.consensus.topology, layout.num_agents,
                                 weights=cfg.consensus.weights,
                                 center_self_weight=cfg.consensus.get("center_self_weight"))
        mixer = ConsensusMixer([a.net for a in agents], topology,
                               include_buffers=bool(cfg.consensus.include_buffers),
                               agent_names=["+".join(sorted(d)) for d in drives])
    loop = CSARLoop(agents, envs=envs, names=layout.names, agent_of_env=layout.agent_of_env,
                    mixer=mixer, order=cfg.consensus.order, mix_every=int(cfg.consensus.every),
                    parallel_envs=bool(cfg.parallel_envs), env_factories=factories,
                    recover_from=_recoverable_errors())
    tracker = SuccessTracker(layout.names, window=window, threshold=threshold)

    state = checkpointer.load(agents, resume_from) if start > 0 else {}
    levels_op = LevelSaver(levels, level_dir=level_dir, agent=agents[0], main=layout.main,
                           window=window, reached=state.get("levels_reached"),
                           measure=level_measure, every=level_every,
                           measured=state.get("levels_measured"))
    runner = Runner(loop, agents=agents, tracker=tracker, checkpointer=checkpointer,
                    logger=None, total_steps=total_steps, every=int(cfg.checkpoint.every),
                    env_resync=str(cfg.checkpoint.get("env_resync", "rebuild")), seed=seed,
                    extra_state=lambda: {"levels_reached": levels_op.reached,
                                         "levels_measured": levels_op.measured})
    rng = runner.restore(state) if start > 0 else None
    runner.logger = logger_from_config(run_dir, cfg.logger, hparams=cfg,
                                       resume_step=start if resume else None)
    runner.register_op("step_log", GroupRates(layout.names))
    if mixer is not None:
        runner.register_op("step_log", Disagreement(
            mixer, every=int(cfg.metrics.get("disagreement_every", 10))))
    if eval_hook is not None:  # frozen greedy evaluation at its steps (experiments/frozen_eval.py)
        runner.register_op("step_log", _eval_op(eval_hook))
    if cfg.get("progress", True):
        runner.register_op("post_step", ProgressBar(total=total_steps, initial=start,
                                                    desc=f"{strategy}", names=layout.names))
    runner.register_op("post_step", levels_op)
    for dest, op in instantiate_callbacks(cfg.get("callbacks"), log=_log, names=layout.names):
        runner.register_op(dest, op)
    if eval_hook is not None and start == 0:  # the start, before any step (if the hook wants)
        start_scalars = eval_hook(step=0, loop=loop, tracker=tracker)
        if start_scalars:
            runner.logger.log(start_scalars, 0)
    result = runner.run(start, rng_state=rng)
    loop.close()
    if cfg.checkpoint.get("clean_on_finish", False):
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)

    save_checkpoint(run_dir / "final.pt", {
        "agents": [a.state_dict() for a in agents], "names": list(layout.names),
        "agent_of_env": list(layout.agent_of_env), "main": layout.main, "strategy": strategy})
    sims = [n for n in layout.names if n != "real"]
    curves = {n: tracker.curve(n).tolist() for n in layout.names}
    plot = plot_run(curves, run_dir / "plots" / "success.png", threshold=threshold,
                    title=f"{strategy}, {len(sims)} sim, seed {seed}",
                    highlight=layout.main, window=window,
                    loss={n: c["loss"] for n, c in runner.curves.items()},
                    epsilon={n: c["epsilon"] for n, c in runner.curves.items()},
                    frozen=getattr(eval_hook, "history", None))  # a FrozenEvalHook's
    summary = {
        "strategy": strategy,
        "num_sim": len(sims),
        "seed": int(seed),
        "steps": tracker.steps(layout.main),
        "main": layout.main,
        "window": window,
        "threshold": threshold,
        "steps_to_threshold": {n: tracker.steps_to_threshold(n) for n in layout.names},
        "final_success": {n: tracker.rate(n) for n in layout.names},
        "history": {n: [int(v) for v in tracker.history[n]] for n in layout.names},
        "levels_reached": levels_op.reached,
        **({"levels_measured": levels_op.measured} if level_measure is not None else {}),
        "stopped_early": result.stopped_early,
        "param_checksum": [param_checksum(a.net) for a in agents],
        "num_mixes": loop.num_mixes,
        "num_recoveries": loop.num_recoveries,
        "topology": cfg.consensus.topology if layout.mixes else None,
        "order": cfg.consensus.order if layout.mixes else None,
        "plot": str(plot),
        "run_dir": str(run_dir),
        "wall_time_s": time.time() - t0,
        # wall seconds of each CSAR iteration (acting, training, mixing; not the frozen
        # evaluations or checkpoints between them)
        "iteration_time_s": [None if v != v else round(v, 4) for v in runner.iteration_time_s],
        **({"frozen_eval": eval_hook.summary()} if eval_hook is not None else {}),
        **dict(extra_summary or {}),
    }
    write_json(run_dir / "metrics.json", summary)
    return summary


def _pretrain_parts(cfg: DictConfig) -> dict[str, Any]:
    agent = {**_plain(cfg.agent), **_plain(cfg.pretrain.agent)}
    agent.pop("average_decay", None)  # a deploy-time copy: pre-training is the same without it
    if not agent.get("explore_local_fraction", 0.0):  # off: the caches from before the option
        agent.pop("explore_local_fraction", None)
        agent.pop("explore_local_sigma", None)
    if not agent.get("dense_reward_weight", 0.0):
        agent.pop("dense_reward_weight", None)
    # the resolved compute precision is part of the pre-training; fp32 (what "auto" resolves to
    # on hardware without native bf16) keeps the cache keys written before agent.precision
    if resolve_precision(agent.pop("precision", "fp32"), cfg.get("device", "cpu"),
                         log=False) == "bf16":
        agent["precision"] = "bf16"
    net = _plain(cfg.net)
    if not net.get("refine_width", 0):  # off: the caches from before the option
        net.pop("refine_width", None)
    env = _plain(cfg.env.sim)
    if not env.get("reward_map", False):  # the sim's privileged map, off
        env.pop("reward_map", None)
    parts: dict[str, Any] = {}
    if _plain(cfg.env.sim).get("reward", "graded") == "graded":
        # the sim's graded reward measures mu to the nearest flat-top centre (it was once
        # the bounding-box centre): caches pre-trained on the old reward are not reused
        parts["graded_mu"] = "top_centres"
    measure = _level_measure_config(cfg)
    if measure is not None:  # frozen levels: another pre-training stop, another cache
        parts["level_measure"] = measure
    return {
        **parts,
        "env": env,
        "net": net,
        "agent": agent,
        "seed": int(cfg.pretrain.seed),
        "window": int(cfg.metrics.window),
        "checkpoint_every": int(cfg.checkpoint.every),
        "env_resync": str(cfg.checkpoint.get("env_resync", "rebuild")),
    }


_ABSENT = object()


def _changing(section: DictConfig, overrides: Any) -> dict[str, Any]:
    """The entries of ``overrides`` that change ``section`` (``None``: remove the key)."""
    plain = _plain(section)
    return {key: value for key, value in _plain(overrides or {}).items()
            if (key in plain if value is None else plain.get(key, _ABSENT) != value)}


def _level_measure_config(cfg: DictConfig) -> dict[str, Any] | None:
    """``pretrain.frozen`` as plain data when levels are frozen greedy success, else None."""
    if str(cfg.pretrain.get("level_measure", "online")) != "frozen":
        return None
    fz = _plain(cfg.pretrain.get("frozen") or {})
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
    cfg = _pretraining_config(cfg)
    parts = _pretrain_parts(cfg)
    cache = Path(cfg.pretrain.cache_dir) / pretrain_key(parts)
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
            (cache / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(parts)))
            levels = sorted({float(lv) for lv in cfg.pretrain.levels if float(lv) <= level}
                            | {level})
            keep = OmegaConf.merge(cfg, {"checkpoint": {"clean_on_finish": False}})
            measure = _level_measure_config(cfg)
            frozen = None
            if measure is not None:
                from csar_torchrl.experiments.frozen_eval import FrozenLevelMeasure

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
    from csar_torchrl.experiments.config_validation import validate_recipe_config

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
    from csar_torchrl.experiments.frozen_eval import make_eval_hook  # None unless frozen_eval.every

    return train(cfg, strategy=cfg.strategy, run_dir=run_dir, total_steps=int(cfg.total_steps),
                 seed=int(cfg.seed), init_state=init_state, levels=levels, level_dir=run_dir,
                 resume=resume, extra_summary=extra,
                 eval_hook=make_eval_hook(cfg, run_dir))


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

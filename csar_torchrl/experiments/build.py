"""The one place that assembles a training run from a recipe config.

:func:`build_run` turns a config and the robots of a run into its parts: every robot's env (and
the factory that rebuilds it), the agents (``cfg.agent``, with ``cfg.real_agent`` for the agent
that drives the real robot alone), the start (a pre-trained state), the consensus mixer, the
:class:`~csar_torchrl.training.csar.CSARLoop`, the
:class:`~csar_torchrl.training.metrics.SuccessTracker`, the
:class:`~csar_torchrl.training.runner.Runner` restored from a checkpoint, its logger and its ops
(those of the run kind, then ``cfg.callbacks``). ``train`` (every single-process strategy,
the pre-training included) and each rank of
:class:`~csar_torchrl.experiments.distributed_run.DistributedCSARRun` build their run with it and
report it with :func:`run_summary`, so both summaries have the same keys.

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

import logging
import os
import random
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.envs.real.interfaces import HardwareError
from csar_torchrl.experiments.callbacks import instantiate_callbacks
from csar_torchrl.experiments.run_checkpoint import RunCheckpointer
from csar_torchrl.experiments.run_logger import logger_from_config
from csar_torchrl.training.agent import PixelDQNAgent
from csar_torchrl.training.agent_config import AgentConfig
from csar_torchrl.training.csar import CSARLoop, derive_seed
from csar_torchrl.training.metrics import SuccessTracker
from csar_torchrl.training.pretrained import load_pretrained
from csar_torchrl.training.runner import (
    ENV_RESYNC_MODES,
    Disagreement,
    Runner,
    RunResult,
    param_checksum,
)
from csar_torchrl.training.strategies import is_real
from csar_torchrl.training.topology import make_topology

_log = logging.getLogger("csar_torchrl.training")

__all__ = [
    "RECOVERABLE_ERRORS",
    "RunParts",
    "build_agents",
    "build_envs",
    "build_run",
    "disagreement_op",
    "env_section",
    "make_env",
    "plain",
    "run_summary",
    "run_topology",
    "seed_everything",
]

#: robot faults after which the loop rebuilds the env and retries the pick
RECOVERABLE_ERRORS: tuple[type[BaseException], ...] = (HardwareError,)


def plain(cfg: Any) -> Any:
    """A config node as plain resolved containers (anything else as it is)."""
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg


def seed_everything(seed: int) -> None:
    """Seeds python, numpy and torch."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def env_section(cfg: DictConfig, robot: str) -> DictConfig:
    """The env config of ``robot``: ``cfg.env.real`` for ``"real"``, ``cfg.env.sim`` else."""
    return cfg.env.real if is_real(robot) else cfg.env.sim


def make_env(env_cfg: DictConfig, seed: int):
    """Instantiates one env config (``_target_`` + kwargs) with ``seed``."""
    return instantiate(env_cfg, seed=int(seed))


def build_envs(cfg: DictConfig, names: Sequence[str], *, seeds: Sequence[int] | None = None):
    """One env per robot (:func:`env_section`), seeded ``seeds`` (default ``0, 1, ...``)."""
    seeds = list(range(len(names))) if seeds is None else list(seeds)
    return [make_env(env_section(cfg, n), s) for n, s in zip(names, seeds, strict=True)]


def build_agents(cfg: DictConfig, action_spec, num: int, *, agent_overrides=None) -> list:
    """``num`` PixelDQNAgents, each with its own net (``cfg.net``), target, replay, optimizer."""
    config = AgentConfig(**{**plain(cfg.agent), **dict(agent_overrides or {})})
    return [PixelDQNAgent(instantiate(cfg.net), action_spec=action_spec, config=config)
            for _ in range(num)]


def run_topology(cfg: DictConfig, m: int, *, real_index: int | None = None):
    """The consensus graph of ``cfg.consensus`` over ``m`` agents (see ``make_topology``)."""
    return make_topology(cfg.consensus.topology, m, real_index=real_index,
                         weights=cfg.consensus.weights,
                         center_self_weight=cfg.consensus.get("center_self_weight"))


@dataclass
class RunParts:
    """What :func:`build_run` assembled; :meth:`run` trains it from :attr:`start`.

    ``names`` are the robots and ``agent_of_env`` the agent of each; ``drives`` holds, per
    agent, the robots it drives; ``state`` is the checkpoint resumed from (``{}`` for a fresh
    run) and ``rng`` its RNG state (``None`` for a fresh run).
    """

    names: list[str]
    agent_of_env: list[int]
    drives: list[set[str]]
    envs: list[Any]
    agents: list[Any]
    mixer: Any
    loop: CSARLoop
    tracker: SuccessTracker
    runner: Runner
    start: int
    state: dict[str, Any]
    rng: Any

    def run(self) -> RunResult:
        """Runs the steps ``start + 1 .. total_steps``, then closes the envs."""
        result = self.runner.run(self.start, rng_state=self.rng)
        self.loop.close()
        return result


def _ops_state(runner: Runner) -> dict[str, Any]:
    """The entries the run's ops keep in every checkpoint (ops with ``checkpoint_state()``)."""
    out: dict[str, Any] = {}
    for ops in runner.ops.values():
        for op in ops:
            if hasattr(op, "checkpoint_state"):
                out.update(op.checkpoint_state())
    return out


def build_run(
    cfg: DictConfig,
    *,
    names: Sequence[str],
    agent_of_env: Sequence[int],
    seed: int,
    checkpointer: RunCheckpointer,
    resume_from: str | os.PathLike | None,
    total_steps: int,
    log_dir: str | os.PathLike,
    resume: bool,
    init_state: Mapping[str, Any] | None = None,
    agent_overrides: Mapping[str, Any] | None = None,
    agent_pins: Mapping[str, Any] | None = None,
    mixer: Callable[[list[Any], list[set[str]]], Any] | None = None,
    actor: Callable[[Any], Any] | None = None,
    parallel_envs: bool = False,
    recover_from: tuple[type[BaseException], ...] = RECOVERABLE_ERRORS,
    hparams: Any | None = None,
    on_checkpoint: Callable[[int], None] | None = None,
    ops: Callable[[RunParts], Iterable[tuple[str, Any]]] | None = None,
    log: logging.Logger = _log,
    callback_kwargs: Mapping[str, Any] | None = None,
) -> RunParts:
    """Assembles a run of ``names`` (robots) from ``cfg``, restored from ``resume_from``.

    Args:
        cfg: the recipe config (sections ``env``, ``net``, ``agent``, ``consensus``,
            ``metrics``, ``checkpoint``, ``logger``; optional ``real_agent``, ``callbacks``).

    Keyword Args:
        names: the robots.
        agent_of_env: the agent index of each robot.
        seed: the run's seed (python / numpy / torch, and every env's reset seeds).
        checkpointer: the run's checkpoints; ``resume_from`` one of its folders, or ``None``.
        total_steps: the last step.
        log_dir: the folder of the run's logger (``logs/``); ``resume``: whether the run resumes
            (its CSV rows past the resume step are dropped).
        init_state: a pre-trained agent state loaded into every agent.
        agent_overrides: agent kwargs over ``cfg.agent``; ``cfg.real_agent`` goes over them for
            an agent that drives the real robot alone, and ``agent_pins`` over everything.
        mixer: ``mixer(agents, drives)`` -> the consensus mixer (``None``: no mixing).
        actor: wraps each agent for acting (default: the agent itself).
        parallel_envs: step the envs in threads (as in ``CSARLoop``).
        recover_from: the faults after which ``CSARLoop`` rebuilds an env and retries.
        hparams: logged as the run's hyper-parameters.
        on_checkpoint: called with the step after each checkpoint.
        ops: ``ops(parts)`` -> ``(destination, op)`` pairs registered in order (an op with
            ``checkpoint_state()`` has its entries saved in every checkpoint), then the ops of
            ``cfg.callbacks`` (instantiated with ``log``, ``names`` and ``callback_kwargs``).
    """
    env_resync = str(cfg.checkpoint.get("env_resync", "rebuild"))
    if env_resync not in ENV_RESYNC_MODES:  # before any env is built (Runner checks it too)
        raise ValueError(f"checkpoint.env_resync must be one of {ENV_RESYNC_MODES}, got "
                         f"{env_resync!r}.")
    names, agent_of_env = list(names), list(agent_of_env)
    seed_everything(seed)
    start = checkpointer.path_step(resume_from) if resume_from is not None else 0
    factories = [partial(make_env, env_section(cfg, n)) for n in names]
    envs = [f(derive_seed(seed, i, start)) for i, f in enumerate(factories)]
    # the real robot's agent may differ (cfg.real_agent: e.g. its own exploration); an agent
    # shared with sim robots (shared_replay) is not the real robot's alone
    real = plain(cfg.get("real_agent") or {})
    drives = [{n for n, a in zip(names, agent_of_env, strict=True) if a == i}
              for i in range(max(agent_of_env) + 1)]
    agents = [build_agents(cfg, envs[0].action_spec, 1, agent_overrides={
        **(agent_overrides or {}), **(real if robots == {"real"} else {}),
        **(agent_pins or {})})[0] for robots in drives]
    if init_state is not None:
        for agent in agents:
            load_pretrained(agent, init_state)
    mix = mixer(agents, drives) if mixer is not None else None
    loop = CSARLoop([a if actor is None else actor(a) for a in agents], envs=envs, names=names,
                    agent_of_env=agent_of_env, mixer=mix, order=cfg.consensus.order,
                    mix_every=int(cfg.consensus.every), parallel_envs=parallel_envs,
                    env_factories=factories, recover_from=recover_from)
    tracker = SuccessTracker(names, window=int(cfg.metrics.window),
                             threshold=float(cfg.metrics.threshold))
    state = checkpointer.load(agents, resume_from) if start > 0 else {}
    runner = Runner(loop, agents=agents, tracker=tracker, checkpointer=checkpointer, logger=None,
                    total_steps=total_steps, every=int(cfg.checkpoint.every),
                    env_resync=env_resync, seed=seed,
                    extra_state=lambda: _ops_state(runner), on_checkpoint=on_checkpoint)
    rng = runner.restore(state) if start > 0 else None
    runner.logger = logger_from_config(log_dir, cfg.logger, hparams=hparams,
                                       resume_step=start if resume else None)
    parts = RunParts(names, agent_of_env, drives, envs, agents, mix, loop, tracker, runner,
                     start, state, rng)
    for dest, op in ops(parts) if ops is not None else ():
        runner.register_op(dest, op)
    for dest, op in instantiate_callbacks(cfg.get("callbacks"), log=log, names=names,
                                          **dict(callback_kwargs or {})):
        runner.register_op(dest, op)
    return parts


def disagreement_op(cfg: DictConfig, mixer: Any) -> Disagreement:
    """The ``consensus/disagreement`` op of ``mixer`` every ``metrics.disagreement_every``."""
    return Disagreement(mixer, every=int(cfg.metrics.get("disagreement_every", 10)))


def run_summary(parts: RunParts, cfg: DictConfig, *, strategy: str, main: str, seed: int,
                run_dir: str | os.PathLike, t0: float, mixes: bool,
                per_robot: Mapping[str, Mapping[str, Any]] | None = None,
                param_checksums: Sequence[float] | None = None, steps: int | None = None,
                stopped_early: bool = False, plot: Any = None,
                **extra: Any) -> dict[str, Any]:
    """The summary (``metrics.json``) of a run; the same keys for every kind of run.

    ``per_robot``: robot -> ``{"history", "final_success", "steps_to_threshold"}`` (default:
    this process's tracker); ``param_checksums``: one per agent (default: this process's);
    ``steps``: the steps run (default: those of ``main``). ``extra`` entries are added last.
    """
    tracker = parts.tracker
    if per_robot is None:
        per_robot = {n: {"history": [int(v) for v in tracker.history[n]],
                         "final_success": tracker.rate(n),
                         "steps_to_threshold": tracker.steps_to_threshold(n)}
                     for n in parts.names}
    robots = list(per_robot)
    return {
        "strategy": strategy,
        "num_sim": sum(not is_real(n) for n in robots),
        "seed": int(seed),
        "steps": len(per_robot[main]["history"]) if steps is None else int(steps),
        "main": main,
        "window": int(cfg.metrics.window),
        "threshold": float(cfg.metrics.threshold),
        "steps_to_threshold": {n: per_robot[n]["steps_to_threshold"] for n in robots},
        "final_success": {n: per_robot[n]["final_success"] for n in robots},
        "history": {n: per_robot[n]["history"] for n in robots},
        "stopped_early": bool(stopped_early),
        "param_checksum": list(param_checksums if param_checksums is not None
                               else [param_checksum(a.net) for a in parts.agents]),
        "num_mixes": parts.loop.num_mixes,
        "num_recoveries": parts.loop.num_recoveries,
        "topology": cfg.consensus.topology if mixes else None,
        "order": cfg.consensus.order if mixes else None,
        "resumed_from": parts.start,
        "plot": None if plot is None else str(plot),
        "run_dir": str(run_dir),
        "wall_time_s": time.time() - t0,
        # wall seconds of each CSAR iteration (acting, training, mixing; not the frozen
        # evaluations or checkpoints between them)
        "iteration_time_s": [None if v != v else round(v, 4)
                             for v in parts.runner.iteration_time_s],
        **extra,
    }

"""One single-process training run of a strategy: :func:`train`, and the pre-training's levels.

:func:`train` runs every strategy of :data:`~csar_torchrl.training.strategies.STRATEGIES` in
one process (the ``sim_only`` pre-training included), from a config assembled by
:func:`~csar_torchrl.experiments.build.build_run`; :class:`LevelSaver` is its op that saves the
agent at each success level of a pre-training (``level_path``). The distributed counterpart is
:mod:`csar_torchrl.experiments.distributed_run`.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from csar_torchrl.consensus import ConsensusMixer
from csar_torchrl.experiments.build import (
    RunParts,
    build_run,
    disagreement_op,
    plain,
    run_summary,
    run_topology,
)
from csar_torchrl.experiments.plotting import plot_run
from csar_torchrl.experiments.run_checkpoint import RunCheckpointer
from csar_torchrl.experiments.run_dir import write_json
from csar_torchrl.modules import resolve_precision
from csar_torchrl.training.checkpoint import capture_rng_state, restore_rng_state, save_checkpoint
from csar_torchrl.training.runner import GroupRates, ProgressBar
from csar_torchrl.training.strategies import is_real, robot_layout

__all__ = ["LevelSaver", "level_path", "train"]


def level_path(cache: str | os.PathLike, level: float) -> Path:
    """The file of a success level: ``<cache>/level_0.50.pt``.

    Examples:
        >>> level_path("pre", 0.5).name
        'level_0.50.pt'
    """
    return Path(cache) / f"level_{float(level):.2f}.pt"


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

    def checkpoint_state(self) -> dict[str, Any]:
        """What every checkpoint keeps of it (the levels reached and measured so far)."""
        return {"levels_reached": self.reached, "levels_measured": self.measured}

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

    Builds the run (:func:`~csar_torchrl.experiments.build.build_run`: robots, agents, mixer,
    loop, runner) with the ops of this strategy (group success rates, consensus disagreement,
    frozen eval, progress bar, level files) and those of ``cfg.callbacks``, runs it, and writes
    ``final.pt``, ``plots/success.png`` and ``metrics.json``
    (:func:`~csar_torchrl.experiments.build.run_summary`).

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
            levels (:class:`~csar_torchrl.experiments.pretrain.FrozenLevelMeasure`: greedy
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
    checkpointer = RunCheckpointer(run_dir / "checkpoints", keep=int(cfg.checkpoint.keep))
    # a bad LATEST falls back to the newest complete checkpoint (with a warning), never to 0
    resume_from = checkpointer.latest() if resume else None
    start = checkpointer.path_step(resume_from) if resume_from is not None else 0
    # precision "auto" is resolved (and logged) once per run, not once per agent
    asked = {**plain(cfg.agent), **(agent_overrides or {})}
    shared = {**(agent_overrides or {}), "precision": resolve_precision(
        str(asked.get("precision", "auto")), asked.get("device", "cpu"))}
    levels_op = None

    def mixer(agents: list[Any], drives: list[set[str]]) -> ConsensusMixer:
        return ConsensusMixer([a.net for a in agents], run_topology(cfg, len(agents)),
                              include_buffers=bool(cfg.consensus.include_buffers),
                              agent_names=["+".join(sorted(d)) for d in drives])

    def ops(parts: RunParts):
        nonlocal levels_op
        levels_op = LevelSaver(levels, level_dir=level_dir, agent=parts.agents[0],
                               main=layout.main, window=int(cfg.metrics.window),
                               reached=parts.state.get("levels_reached"), measure=level_measure,
                               every=level_every, measured=parts.state.get("levels_measured"))
        yield "step_log", GroupRates(layout.names)
        if parts.mixer is not None:
            yield "step_log", disagreement_op(cfg, parts.mixer)
        if eval_hook is not None:  # frozen greedy evaluation at its steps (frozen_eval.py)
            yield "step_log", _eval_op(eval_hook)
        if cfg.get("progress", True):
            yield "post_step", ProgressBar(total=total_steps, initial=start, desc=f"{strategy}",
                                           names=layout.names)
        yield "post_step", levels_op

    parts = build_run(cfg, names=layout.names, agent_of_env=layout.agent_of_env, seed=seed,
                      checkpointer=checkpointer, resume_from=resume_from,
                      total_steps=total_steps, log_dir=run_dir, resume=resume,
                      init_state=init_state, agent_overrides=shared,
                      mixer=mixer if layout.mixes else None,
                      parallel_envs=bool(cfg.parallel_envs), hparams=cfg, ops=ops)
    if eval_hook is not None and start == 0:  # the start, before any step (if the hook wants)
        start_scalars = eval_hook(step=0, loop=parts.loop, tracker=parts.tracker)
        if start_scalars:
            parts.runner.logger.log(start_scalars, 0)
    result = parts.run()
    if cfg.checkpoint.get("clean_on_finish", False):
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)

    save_checkpoint(run_dir / "final.pt", {
        "agents": [a.state_dict() for a in parts.agents], "names": list(layout.names),
        "agent_of_env": list(layout.agent_of_env), "main": layout.main, "strategy": strategy})
    tracker, runner = parts.tracker, parts.runner
    sims = [n for n in layout.names if not is_real(n)]
    plot = plot_run({n: tracker.curve(n).tolist() for n in layout.names},
                    run_dir / "plots" / "success.png", threshold=float(cfg.metrics.threshold),
                    title=f"{strategy}, {len(sims)} sim, seed {seed}",
                    highlight=layout.main, window=int(cfg.metrics.window),
                    loss={n: c["loss"] for n, c in runner.curves.items()},
                    epsilon={n: c["epsilon"] for n, c in runner.curves.items()},
                    frozen=getattr(eval_hook, "history", None))  # a FrozenEvalHook's
    summary = run_summary(
        parts, cfg, strategy=strategy, main=layout.main, seed=seed, run_dir=run_dir, t0=t0,
        mixes=layout.mixes, stopped_early=result.stopped_early, plot=plot,
        levels_reached=levels_op.reached,
        **({"levels_measured": levels_op.measured} if level_measure is not None else {}),
        **({"frozen_eval": eval_hook.summary()} if eval_hook is not None else {}),
        **dict(extra_summary or {}))
    write_json(run_dir / "metrics.json", summary)
    return summary

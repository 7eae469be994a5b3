"""Frozen evaluation of runs: run folders, a config's eval cells, tables, plots, the training hook.

The application side of :mod:`csar_torchrl.training.evaluate` (which holds the held-out seeds,
the Wilson interval, :func:`~csar_torchrl.training.evaluate.evaluate_policy` and the baselines,
and reads no run folder or config):

* :func:`load_policy` turns a run folder (``config.yaml`` + ``final.pt`` or a checkpoint) into
  the deployed greedy actor; :func:`load_final_agent_state` reads one agent's final state.
* :func:`evaluate_cells` evaluates policies on every cell ``(robot, object_set)`` of a recipe
  config (:func:`make_eval_env`) on the same held-out scenes; :func:`format_table` and
  :func:`plot_eval_table` report them.
* :class:`FrozenEvalHook` evaluates the agents at checkpoints during training
  (``train(..., eval_hook=...)``, built from a config by :func:`make_eval_hook`).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Categorical
from torchrl.envs.utils import RandomPolicy

from csar_torchrl.experiments.build import env_section, make_env
from csar_torchrl.experiments.plotting import eval_table_figure, plot_frozen_vs_online, save_figure
from csar_torchrl.experiments.run_dir import write_json
from csar_torchrl.modules import D4Average, QMapFilter, SealFilter, make_q_actor
from csar_torchrl.training.checkpoint import (
    CheckpointError,
    capture_rng_state,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
)
from csar_torchrl.training.evaluate import (
    HELDOUT_SEED_BASE,
    cell_ground_truth,
    evaluate_policy,
)
from csar_torchrl.training.metrics import (
    frozen_curve_auc,
    perfect_policy_band,
    steps_to_frozen_threshold,
)
from csar_torchrl.training.strategies import is_real, robot_layout

__all__ = [
    "FrozenEvalHook",
    "cell_rim_radius",
    "eval_table_figure",
    "evaluate_cells",
    "format_table",
    "load_final_agent_state",
    "kept_policy_steps",
    "load_policy",
    "make_eval_env",
    "policy_path",
    "make_eval_hook",
    "plot_eval_table",
]


logger = logging.getLogger(__name__)

#: the run sub-folder where the frozen evaluation keeps each policy it scored
POLICY_DIR = "policies"


# ----------------------------------------------------------------------------- runs
def _run_config(run_dir: Path):
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"{run_dir} has no config.yaml; pass a run folder written by a csar_torchrl recipe "
            "(runs/<recipe>/<timestamp>/)."
        )
    return OmegaConf.load(path)


def load_final_agent_state(run_dir: str | os.PathLike, robot: str = "real") -> dict[str, Any]:
    """The final state of the agent that drove ``robot`` in a finished run (``final.pt``)."""
    path = Path(run_dir) / "final.pt"
    state = load_checkpoint(path)
    if robot not in state["names"]:
        raise ValueError(f"run {run_dir} has robots {state['names']}, no {robot!r}; pass a run "
                         "of strategy sim_and_real / sim_to_real / shared_replay.")
    return state["agents"][state["agent_of_env"][state["names"].index(robot)]]


def policy_path(run_dir: str | os.PathLike, robot: str, step: int) -> Path:
    """Where :class:`FrozenEvalHook` keeps the policy of ``robot`` it evaluated at ``step``."""
    return Path(run_dir) / POLICY_DIR / robot / f"step_{int(step):06d}.pt"


def kept_policy_steps(run_dir: str | os.PathLike, robot: str = "real") -> list[int]:
    """The steps whose evaluated policy of ``robot`` the run kept (``policies/<robot>/``)."""
    folder = Path(run_dir) / POLICY_DIR / robot
    if not folder.is_dir():
        return []
    return sorted(int(p.stem[5:]) for p in folder.glob("step_*.pt")
                  if p.stem[5:].isdigit() and not p.is_symlink())


def _agent_state(run_dir: Path, cfg, robot: str, step: int | None) -> dict[str, Any]:
    if step is None:
        return load_final_agent_state(run_dir, robot)
    kept = policy_path(run_dir, robot, step)
    if kept.is_file():  # the policy a frozen evaluation scored at that step (step 0: the start)
        return load_checkpoint(kept)
    folder = run_dir / "checkpoints" / f"step_{int(step):06d}"
    if not (folder / "state.pt").is_file():
        steps = kept_policy_steps(run_dir, robot)
        raise FileNotFoundError(
            f"{run_dir} kept no policy of {robot!r} at step {step}: neither {kept} nor a "
            f"checkpoint {folder.name}. Kept steps: {steps or 'none'} (frozen_eval.every with "
            "frozen_eval.keep_policies=true keeps one per evaluated step)."
        )
    state = load_checkpoint(folder / "state.pt")
    layout = robot_layout(str(cfg.strategy), int(cfg.num_sim))
    if robot not in layout.names:
        raise ValueError(f"run {run_dir} has robots {list(layout.names)}, no {robot!r}.")
    return state["loop"]["agents"][layout.agent_of_env[layout.names.index(robot)]]


def load_policy(
    run_dir: str | os.PathLike, robot: str = "real", *, step: int | None = None,
    averaged: bool | None = None, d4_average: bool = False, q_filter: int = 1,
    q_filter_mode: str = "min", seal_rim_radius: float | None = None, seal_margin: float = 0.0,
    device: str | torch.device = "cpu",
) -> TensorDictModuleBase:
    """The deployed greedy policy of ``robot`` in a run folder (a TorchRL ``QValueActor``).

    The net is built from the run's ``config.yaml`` (``net`` section) and loaded from
    ``final.pt``, or with ``step=N`` from the policy the run's frozen evaluation kept at step
    ``N`` (``policies/<robot>/step_<N>.pt``; ``N = 0`` is the start) or else the checkpoint
    ``checkpoints/step_<N>/state.pt``, with ``torch.load(weights_only=True)``;
    the actor is in eval mode (BatchNorm running statistics) and writes ``"action"`` for a
    TensorDict of heightmaps, on the sim or on a robot.

    ``averaged``: the agent's averaged network (``agent.average_decay > 0``) or the trained net
    itself; ``None`` (default) takes the averaged one where the run kept one, which is what
    the run's own frozen evaluation scored. ``d4_average``: act on the Q-map averaged over the
    heightmap's 8 flips and quarter turns (:class:`~csar_torchrl.modules.D4Average`, 8 forward
    passes per action). ``q_filter=k`` (odd, > 1): act on the ``k x k`` minimum (or, with
    ``q_filter_mode="mean"``, the mean) of the Q-map (:class:`~csar_torchrl.modules.QMapFilter`:
    the middle of what the net rates well rather than its single highest pixel), after the D4
    average when both are asked for. ``seal_rim_radius`` (metres, e.g. 0.013 for the
    simulated real cell's cup): act on the net's best cell among those where a rim of that
    radius plus ``seal_margin`` has room on a flat top of the depth heightmap
    (:class:`~csar_torchrl.modules.SealFilter`, at the run's heightmap resolution for
    ``robot``), after the other filters.

    Raises:
        CheckpointError: the checkpoint is missing, corrupted or does not fit the config.

    Examples:
        >>> # actor = load_policy("runs/csar/2026-01-01_12-00-00", "real")
        >>> # td = actor(env.reset()); env.step(td)
    """
    run_dir = Path(run_dir)
    cfg = _run_config(run_dir)
    state = _agent_state(run_dir, cfg, robot, step)
    net = instantiate(cfg.net)
    if averaged and "averaged_net" not in state:
        raise ValueError(f"the {robot!r} agent of {run_dir} kept no averaged network "
                         "(agent.average_decay was 0); pass averaged=False or None.")
    use_average = averaged is not False and "averaged_net" in state
    try:
        net.load_state_dict(state["averaged_net" if use_average else "net"])
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(
            f"the checkpoint of {robot!r} in {run_dir} does not fit the run's net config "
            f"({str(err).splitlines()[0]}); was config.yaml edited after training?"
        ) from err
    net = net.to(device).eval()
    if d4_average:
        net = D4Average(net).eval()
    if q_filter != 1:
        net = QMapFilter(net, kernel=q_filter, mode=q_filter_mode).eval()
    if seal_rim_radius is not None:
        section = env_section(cfg, robot)
        net = SealFilter(net, rim_radius=seal_rim_radius, margin=seal_margin,
                         heightmap_resolution=float(section.heightmap_resolution)).eval()
    n = int(state["config"]["num_actions"])
    actor = make_q_actor(net, action_spec=Categorical(n, device=device),
                         use_action_mask=bool(state["config"].get("use_action_mask", False)))
    return actor.eval()


def make_eval_env(cfg, robot: str, object_set: str, *, seed: int = HELDOUT_SEED_BASE):
    """The eval env of a cell: the run's ``env.sim`` / ``env.real`` with ``object_set``."""
    kind = "real" if is_real(robot) else "sim"
    if kind not in cfg.env:
        raise ValueError(f"the config has no env.{kind} section; cells are 'sim' or 'real'.")
    section = OmegaConf.create(OmegaConf.to_container(cfg.env[kind], resolve=True))
    section.object_set = object_set  # a plain copy: hydra's configs refuse new keys (struct)
    if kind == "sim":
        # a cell is its set at the sim's own sizes: a footprint or cube size chosen for
        # training (env.sim.footprint_scale / object_size, e.g. the real cell's) leaves the
        # held-out scenes, and the baselines', as they are
        section.pop("footprint_scale", None)
        section.pop("object_size", None)
        section.pop("seal", None)  # a training cup (e.g. the real one's) leaves the cell as it is
        section.pop("reward_map", None)  # the sim's privileged training signal, not an input
    return make_env(section, seed)


def cell_rim_radius(env) -> float:
    """The rim radius (metres) of the cup a simulated cell picks with (its ground truth's:
    ``SimUR5Env``'s ``SealCheck``, or the seal rule of a ``RealUR5Env`` over simulated
    hardware). A real robot's is its cup's datasheet value (the simulated real cell's: 0.013).

    Raises:
        ValueError: ``env`` is not a simulated cell.
    """
    try:
        return cell_ground_truth(env).rim_radius
    except ValueError as err:
        raise ValueError(f"{err} Pass the cup's rim radius (metres) instead, e.g. "
                         "seal_rim_radius=0.013.") from None


def evaluate_cells(
    policies: Mapping[str, Any],
    cfg,
    *,
    robots: Sequence[str] = ("sim", "real"),
    object_sets: Sequence[str] = ("cubes", "cylinders", "novel"),
    num_scenes: int = 20,
    picks_per_scene: int = 5,
    seed_stream: int = 0,
    ground_truth: bool = False,
    avoid_failed_radius: float = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Every policy on every cell ``(robot, object_set)``, on the same held-out scenes.

    Args:
        policies: name -> policy, or name -> factory ``env -> policy`` (a callable that is not
            a policy: a class or function whose first parameter is the env, e.g. the entries of
            :func:`make_baselines`).
        cfg: a recipe config with ``env.sim`` / ``env.real`` sections.
        avoid_failed_radius: :func:`evaluate_policy`'s failure memory (0: plain greedy).

    Returns:
        ``results[policy][f"{robot}/{object_set}"]`` = :meth:`EvalResult.summary`.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {name: {} for name in policies}
    for robot in robots:
        for object_set in object_sets:
            cell = f"{robot}/{object_set}"
            env = make_eval_env(cfg, robot, object_set)
            try:
                for name, pol in policies.items():
                    policy = pol(env) if _is_factory(pol) else pol
                    res = evaluate_policy(policy, env, num_scenes=num_scenes,
                                          picks_per_scene=picks_per_scene,
                                          seed_stream=seed_stream, ground_truth=ground_truth,
                                          avoid_failed_radius=avoid_failed_radius)
                    out[name][cell] = res.summary()
                    if progress is not None:
                        s = out[name][cell]
                        progress(f"{name:<12} {cell:<16} {s['success']:.2f} "
                                 f"[{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}] "
                                 f"retry {s['retry_rate']:.2f}")
            finally:
                env.close()
    return out


def _is_factory(obj: Any) -> bool:
    """Baseline factories are classes/functions of the env, not TensorDict policies."""
    return (isinstance(obj, type) and issubclass(obj, TensorDictModuleBase)) or (
        callable(obj) and not isinstance(obj, (torch.nn.Module, RandomPolicy))
        and not hasattr(obj, "act"))


def format_table(results: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """A markdown table: one row per policy, one column per cell, ``rate [Wilson 95 %]``."""
    cells = list(dict.fromkeys(c for row in results.values() for c in row))
    lines = ["| policy | " + " | ".join(cells) + " |", "|---" * (len(cells) + 1) + "|"]
    for name, row in results.items():
        vals = []
        for c in cells:
            s = row.get(c)
            vals.append("" if s is None else
                        f"{s['success']:.2f} [{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}]")
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- training hook
class FrozenEvalHook:
    """Frozen greedy evaluation of training agents every ``every`` steps (and at the end).

    ``train(..., eval_hook=hook)`` calls ``hook(step=..., loop=..., tracker=...)`` after every
    iteration; at evaluation steps the agent of each robot in ``robots`` picks greedily on the
    held-out scenes of every cell of ``object_sets`` (the same scenes at every step), the global
    RNG states are restored afterwards (training is unchanged by evaluating), and scalars
    ``frozen/<robot>/<cell>/success`` are returned for the run's logger. ``run_dir`` then holds
    ``frozen_eval.json`` (every evaluation, the online windowed success at the same steps,
    "steps until the frozen policy reaches the threshold") and ``plots/frozen_vs_online.png``.

    Args:
        cfg: the run config (``env`` sections; ``metrics.threshold``).

    Keyword Args:
        run_dir: the run folder.
        every: evaluation period in training steps.
        total_steps: the run's last step (always evaluated).
        robots: robots whose agents are evaluated (``"real"``, ``"sim0"``, ...).
        cells: ``"real"`` and/or ``"sim"`` (the env kinds evaluated on).
        object_sets: object sets of the eval cells, evaluated at every evaluation step.
        final_object_sets: object sets evaluated at the last step only (e.g. the novel shapes
            of a study whose curve is on cubes).
        at_start: also evaluate at step 0, the start, before any training step (called by
            ``train`` as ``hook(step=0, ...)``).
        keep_policies: keep the policy scored at each evaluation step as
            ``policies/<robot>/step_<N>.pt`` (:func:`policy_path`), so that
            ``load_policy(run_dir, robot, step=N)`` loads it for every evaluated ``N``.
            Keeping reads the agent only: the training trajectory is the same with or without.
        num_scenes, picks_per_scene, seed_stream: as in :func:`evaluate_policy`.
    """

    def __init__(self, cfg, *, run_dir: str | os.PathLike, every: int, total_steps: int,
                 robots: Sequence[str] = ("real",), cells: Sequence[str] = ("real",),
                 object_sets: Sequence[str] = ("cubes",), final_object_sets: Sequence[str] = (),
                 at_start: bool = False, keep_policies: bool = False, num_scenes: int = 20,
                 picks_per_scene: int = 5, seed_stream: int = 0) -> None:
        if int(every) < 1:
            raise ValueError(f"frozen evaluation period must be >= 1 step, got {every}.")
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.every, self.total_steps = int(every), int(total_steps)
        self.robots, self.cells = list(robots), list(cells)
        self.object_sets = list(object_sets)
        self.final_object_sets = [o for o in final_object_sets if o not in self.object_sets]
        self.at_start, self.keep_policies = bool(at_start), bool(keep_policies)
        self.num_scenes, self.picks_per_scene = int(num_scenes), int(picks_per_scene)
        self.seed_stream = int(seed_stream)
        self.threshold = float(cfg.metrics.threshold) if "metrics" in cfg else 0.8
        self.history: dict[str, list[dict[str, Any]]] = {r: [] for r in self.robots}
        self._envs: dict[str, Any] = {}
        self._bands: dict[str, Any] = {}  # robot -> the perfect-policy band of its schedule
        old = self.run_dir / "frozen_eval.json"
        if old.is_file():  # a resumed run: keep the evaluations before the resume point
            prev = json.loads(old.read_text()).get("history", {})
            self.history.update({r: list(prev.get(r, [])) for r in self.robots})

    def _env(self, cell: str):
        if cell not in self._envs:
            robot, object_set = cell.split("/")
            self._envs[cell] = make_eval_env(self.cfg, robot, object_set)
        return self._envs[cell]

    def due(self, step: int) -> bool:
        """Whether ``step`` is an evaluation step (every ``every``, the last, step 0 if
        ``at_start``)."""
        if step == 0:
            return self.at_start
        return step % self.every == 0 or step == self.total_steps

    def _keep(self, robot: str, step: int, agent: Any) -> None:
        state = agent.state_dict()
        keep = {k: state[k] for k in ("config", "net", "averaged_net") if k in state}
        save_checkpoint(policy_path(self.run_dir, robot, step), {"step": int(step), **keep})

    def __call__(self, *, step: int, loop: Any, tracker: Any) -> dict[str, float]:
        if not self.due(step):
            return {}
        rng = capture_rng_state()
        scalars: dict[str, float] = {}
        try:
            for robot in [r for r in self.robots if r not in loop.names]:
                # e.g. sim0 in a sim_to_real run: nothing to score, said once
                logger.info("frozen_eval.robots has %r; this run has robots %s: it is not "
                            "evaluated", robot, list(loop.names))
                self.robots.remove(robot)
                self.history.pop(robot, None)
            for robot in self.robots:
                agent = loop.agents[loop.agent_of_env[loop.names.index(robot)]]
                if robot not in self._bands:
                    self._bands[robot] = self._null_band(agent, tracker.window)
                # the policy a user deploys: the averaged network where the agent keeps one
                deployed = getattr(agent, "deployed_actor", lambda: None)()
                deployed = agent if deployed is None else deployed
                entry: dict[str, Any] = {"step": int(step), "online": tracker.rate(robot),
                                         "cells": {}}
                self.history[robot] = [e for e in self.history[robot] if e["step"] < step]
                sets = self.object_sets + (self.final_object_sets
                                           if step == self.total_steps else [])
                for kind in self.cells:
                    for object_set in sets:
                        cell = f"{kind}/{object_set}"
                        res = evaluate_policy(deployed, self._env(cell),
                                              num_scenes=self.num_scenes,
                                              picks_per_scene=self.picks_per_scene,
                                              seed_stream=self.seed_stream)
                        entry["cells"][cell] = res.summary()
                        scalars[f"frozen/{robot}/{cell}/success"] = res.success_rate
                self.history[robot].append(entry)
                if self.keep_policies:
                    self._keep(robot, step, agent)
        finally:
            restore_rng_state(rng)
        self._write(tracker)
        if step == self.total_steps:
            self.close()
        return scalars

    def summary(self) -> dict[str, Any]:
        """Steps until each robot's frozen policy reaches the threshold, per cell; last rates."""
        out: dict[str, Any] = {"every": self.every, "threshold": self.threshold,
                               "num_picks": self.num_scenes * self.picks_per_scene,
                               "steps_to_threshold": {}, "final": {}}
        for robot, hist in self.history.items():
            cells = list(hist[-1]["cells"]) if hist else []
            out["steps_to_threshold"][robot] = {
                c: steps_to_frozen_threshold(hist, c, threshold=self.threshold) for c in cells}
            out["final"][robot] = {c: hist[-1]["cells"][c]["success"] for c in cells}
            if hist:
                out.setdefault("auc", {})[robot] = {
                    c: frozen_curve_auc(hist, c, last_step=self.total_steps)
                    for c in dict.fromkeys(c for e in hist for c in e["cells"])}
                out.setdefault("start", {})[robot] = (
                    {c: v["success"] for c, v in hist[0]["cells"].items()}
                    if hist[0]["step"] == 0 else None)
        return out

    def _null_band(self, agent: Any, window: int) -> tuple[np.ndarray, np.ndarray] | None:
        cfg = getattr(agent, "config", None)  # an AgentConfig
        if getattr(cfg, "eps_init", None) is None:
            return None
        lo, _, hi = perfect_policy_band(
            total_steps=self.total_steps, window=window, eps_init=cfg.eps_init,
            eps_end=cfg.eps_end, annealing_num_steps=cfg.annealing_num_steps,
            random_success=NULL_RANDOM_SUCCESS)
        return lo, hi

    def _write(self, tracker: Any) -> None:
        write_json(self.run_dir / "frozen_eval.json",
                   {**self.summary(), "history": self.history})
        plot_frozen_vs_online(self.history, {r: tracker.curve(r) for r in self.robots},
                               self.run_dir / "plots" / "frozen_vs_online.png",
                               threshold=self.threshold, bands=self._bands)

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs = {}


def make_eval_hook(cfg, run_dir: str | os.PathLike) -> FrozenEvalHook | None:
    """The :class:`FrozenEvalHook` of a recipe config's ``frozen_eval`` section, or ``None``
    when the section is missing or ``frozen_eval.every`` is 0 (off)."""
    fe = cfg.get("frozen_eval") if hasattr(cfg, "get") else None
    if not fe or not int(fe.get("every", 0)):
        return None
    return FrozenEvalHook(
        cfg, run_dir=run_dir, every=int(fe.every), total_steps=int(cfg.total_steps),
        robots=list(fe.get("robots", ["real"])), cells=list(fe.get("cells", ["real"])),
        object_sets=list(fe.get("object_sets", ["cubes", "cylinders", "novel"])),
        final_object_sets=list(fe.get("final_object_sets") or []),
        at_start=bool(fe.get("at_start", False)),
        keep_policies=bool(fe.get("keep_policies", False)),
        num_scenes=int(fe.get("num_scenes", 20)), picks_per_scene=int(fe.get("picks_per_scene", 5)),
        seed_stream=int(fe.get("seed_stream", 0)))


def plot_eval_table(table: Mapping[str, Mapping[str, Mapping[str, Any]]],
                    path: str | os.PathLike, *, threshold: float = 0.8) -> Path:
    """Grouped bars of :func:`evaluate_cells`' results as a PNG (:func:`eval_table_figure`)."""
    return save_figure(eval_table_figure(table, threshold=threshold), path)


#: the success of a uniformly random pick assumed for the perfect-policy band (the random
#: baseline on the simulated real cell's cubes: 0.04, README)
NULL_RANDOM_SUCCESS = 0.05

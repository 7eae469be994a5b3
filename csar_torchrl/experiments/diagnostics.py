"""Diagnostics of learned and baseline policies on held-out scenes (``recipes/diagnose.py``).

What the frozen evaluation (:mod:`~csar_torchrl.experiments.frozen_eval`,
``recipes/evaluate_policy.py``) does not say on its own:

* :func:`evaluate_start`: the pre-trained start alone (no CSAR step) on every cell;
* :func:`heuristic_through_stride`: the depth heuristic through a stride-``s`` Q-map (is the
  lite net's output resolution the limit?);
* :func:`best_pixel_by_kind`: per object kind, whether each policy's best pixel on each object
  lies where the cell's cup seals (ground truth): "ranks the objects badly" against "aims at
  the wrong spot of an object";
* :func:`failure_diagnosis`: a finished run's frozen real agent and the heuristic on the real
  cells, each failure split into off the object / on it but unsealable / sealable;
* :func:`reset_failures`: the real cell's robot reset, counted: bin picks that fail.

Every function returns plain dicts (JSON-ready); the recipe prints and writes them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from csar_torchrl.experiments.build import build_agents
from csar_torchrl.experiments.frozen_eval import (
    HELDOUT_SEED_BASE,
    evaluate_cells,
    load_policy,
    make_eval_env,
)
from csar_torchrl.experiments.pretrain import ensure_pretrained
from csar_torchrl.modules import DepthHeuristicPolicy
from csar_torchrl.training.evaluate import cell_ground_truth, make_baselines
from csar_torchrl.training.pretrained import load_pretrained

__all__ = [
    "DIAGNOSTICS",
    "PooledHeuristic",
    "best_pixel_by_kind",
    "evaluate_start",
    "failure_diagnosis",
    "heuristic_through_stride",
    "kinds_policies",
    "reset_failures",
    "start_agent",
]

#: the diagnostics ``recipes/diagnose.py`` runs (``diagnostic=<name>``)
DIAGNOSTICS = ("start", "bottleneck", "kinds", "failures", "reset")


def start_agent(cfg, init_state: Mapping[str, Any]):
    """An agent of ``cfg``'s net holding the pre-trained start ``init_state`` (greedy via
    ``agent.act(td, explore=False)``)."""
    env = make_eval_env(cfg, "real", "cubes")
    try:
        (agent,) = build_agents(cfg, env.action_spec, 1)
    finally:
        env.close()
    load_pretrained(agent, init_state)
    return agent


def _greedy(agent):
    return lambda td: agent.act(td, explore=False)


def evaluate_start(cfg, *, name: str | None = None, **cells) -> dict[str, Any]:
    """The pre-trained start of ``cfg`` (``pretrain.level``; cached, trained if missing) on
    every cell of ``cells`` (:func:`~csar_torchrl.experiments.frozen_eval.evaluate_cells`'
    keywords), greedy and frozen.

    Returns:
        ``{"results": {name: {cell: summary}}, "pretrained": <the start's info>}``.
    """
    level = float(cfg.pretrain.level)
    init_state, info = ensure_pretrained(cfg, level)
    name = name or f"pre-trained start, level {level:.1f}"
    # the agent itself: evaluate_policy acts with it greedily, BatchNorm in eval mode
    res = evaluate_cells({name: start_agent(cfg, init_state)}, cfg, **cells)
    return {"results": res, "pretrained": dict(info)}


class PooledHeuristic(DepthHeuristicPolicy):
    """The depth heuristic whose scores are average-pooled ``stride x stride`` and upsampled
    bilinearly, as :class:`~csar_torchrl.modules.SuctionNet`'s lite Q-map is.

    Args:
        stride: the Q-map's stride (1: the heuristic itself).
    """

    def __init__(self, *, stride: int) -> None:
        super().__init__()
        self.stride = int(stride)

    def forward(self, td):
        import torch.nn.functional as F

        td = super().forward(td)
        v = td["action_value"]
        size = tuple(td["depth_heightmap"].shape[-2:])
        q = F.avg_pool2d(v.reshape(-1, 1, *size).float(), self.stride)
        q = F.interpolate(q, size=size, mode="bilinear", align_corners=False).reshape(v.shape)
        td["action_value"], td["action"] = q, q.argmax(-1)
        return td


def heuristic_through_stride(cfg, *, strides: Sequence[int] = (2, 4), **cells) -> dict[str, Any]:
    """The depth heuristic through a stride-``s`` Q-map for each of ``strides`` on the cells.

    Returns:
        ``{f"heuristic through a stride-{s} Q-map": {cell: summary}}``.
    """
    policies = {f"heuristic through a stride-{s} Q-map": (lambda env, s=s: PooledHeuristic(
        stride=s)) for s in strides}
    return evaluate_cells(policies, cfg, **cells)


def _run_policies(runs: Sequence[str | os.PathLike], robots: Sequence[str]) -> dict[str, Any]:
    return {f"csar {robot} (frozen), {Path(r).name}": load_policy(r, robot)
            for r in runs for robot in robots}


def best_pixel_by_kind(policies: Mapping[str, Any], cfg, *, robots: Sequence[str] = ("sim", "real"),
                       object_set: str = "novel", num_scenes: int = 12) -> dict[str, Any]:
    """Per object kind: is each policy's best pixel on each object one the cell's cup seals on?

    On each held-out scene (fresh, before any pick) every object's top cells and the sealable
    cells come from the simulated world (the cell ground truth's ``object_tops`` and
    ``sealable``); a policy's choice on an object is its highest-valued pixel among that
    object's cells.

    Args:
        policies: name -> a policy writing ``action_value`` (a TensorDict module or callable).
        cfg: a recipe config with ``env.sim`` / ``env.real``.
        robots: the cells' env kinds.
        object_set: the cells' object set.
        num_scenes: held-out scenes per cell.

    Returns:
        ``{policy: {cell: {kind: {"sealable": k, "objects": n, "rate": k / n}}}}``.
    """
    counts: dict[str, dict[str, dict[str, list[int]]]] = {}
    for robot in robots:
        cell = f"{robot}/{object_set}"
        for sc in range(num_scenes):
            env = make_eval_env(cfg, robot, object_set, seed=HELDOUT_SEED_BASE + sc)
            try:
                td = env.reset()
                truth = cell_ground_truth(env)
                ok, tops = truth.sealable(), truth.object_tops()
                for name, pol in policies.items():
                    with torch.no_grad():
                        q = pol(td.clone())["action_value"].reshape(ok.shape).float().numpy()
                    for kind, mask in tops.values():
                        best = np.unravel_index(np.argmax(np.where(mask, q, -np.inf)), ok.shape)
                        c = counts.setdefault(name, {}).setdefault(cell, {}).setdefault(
                            kind, [0, 0])
                        c[0] += int(ok[best])
                        c[1] += 1
            finally:
                env.close()
    return {name: {cell: {kind: {"sealable": k, "objects": n, "rate": k / n}
                          for kind, (k, n) in sorted(by_kind.items())}
                   for cell, by_kind in cells.items()} for name, cells in counts.items()}


def kinds_policies(cfg, runs: Sequence[str | os.PathLike], *,
                   robots_of_run: Sequence[str] = ("real", "sim0"),
                   with_start: bool = False) -> dict[str, Any]:
    """The policies :func:`best_pixel_by_kind` compares: the runs' frozen agents, the start of
    ``cfg`` (``with_start``) and the depth heuristic."""
    policies = _run_policies(runs, robots_of_run)
    if with_start:
        level = float(cfg.pretrain.level)
        agent = start_agent(cfg, ensure_pretrained(cfg, level)[0])
        policies[f"pre-trained start, level {level:.1f}"] = _greedy(agent)
    policies["heuristic"] = DepthHeuristicPolicy()
    return policies


#: the failure split of :func:`failure_diagnosis`
FAILURE_KEYS = ("success", "retry_share", "failures_off_object", "failures_unsealable_on_object",
                "failures_sealable")


def failure_diagnosis(run_dir: str | os.PathLike, *, robots: Sequence[str] = ("real",),
                      **cells) -> dict[str, Any]:
    """Why a finished run's frozen real agent fails, beside the depth heuristic's: each
    failure off the object, on it but where the cup cannot seal, or on a sealable cell
    (ground truth, :func:`~csar_torchrl.experiments.frozen_eval.evaluate_cells` with
    ``ground_truth=True``) on the run's own cells.

    Returns:
        ``{policy: {cell: summary}}`` (the summaries hold :data:`FAILURE_KEYS`).
    """
    run = Path(run_dir)
    cfg = OmegaConf.load(run / "config.yaml")
    policies = {"csar real (frozen)": load_policy(run, "real"),
                **make_baselines(("heuristic",))}
    return evaluate_cells(policies, cfg, robots=tuple(robots), ground_truth=True, **cells)


def reset_failures(*, object_sets: Sequence[str] = ("cubes", "cylinders", "novel"),
                   num_cells: int = 8, episodes: int = 4, picks: int = 5) -> dict[str, Any]:
    """The real cell's robot reset, counted: ``num_cells`` simulated cells x ``episodes``
    episodes of ``picks`` picks at the true object centres, then the robot's reset from the bin.

    Returns:
        ``{object_set: {"bin_picks": n, "failures": k}}``.
    """
    from csar_torchrl.envs.heightmap import Workspace
    from csar_torchrl.envs.real import RealUR5Env, SimulatedHardware

    ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
    out = {}
    for oset in object_sets:
        put = fail = 0
        for seed in range(num_cells):
            hw = SimulatedHardware(ws, camera_resolution=(320, 180), num_objects=6,
                                   object_set=oset, seed=seed)
            env = RealUR5Env.fast(hardware=hw, num_objects=6, max_steps=None,
                                  max_consecutive_failures=None)
            try:
                td = env.reset()
                for _ in range(episodes):
                    for b in hw.cell.world.objects_in_workspace()[:picks]:
                        i, j = ws.world_to_pixel(*hw.cell.world.object_position(b)[:2])
                        td["action"] = torch.tensor(int(i) * ws.shape[1] + int(j))
                        td = env.step(td)["next"]
                    in_bin = env.backend.num_objects - env.backend.object_count()
                    f0 = env.backend.bin_pick_failures
                    td = env.reset()
                    put += in_bin
                    fail += env.backend.bin_pick_failures - f0
            finally:
                env.close()
        out[oset] = {"bin_picks": put, "failures": fail}
    return out

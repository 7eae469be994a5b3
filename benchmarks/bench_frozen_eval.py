"""Frozen greedy evaluation of the default CSAR run against the baselines, on the same scenes.

    # baselines (random, depth heuristic, ground-truth oracle) on every cell, 100 picks a cell
    python benchmarks/bench_frozen_eval.py baselines
    # one run of the studies' reference config (REFERENCE: the recipe's default until
    # 2026-12-17) plus overrides (seed s) with frozen eval every 50 steps, then the table of
    # its frozen real / sim0 agents and of the pre-trained start on every cell
    python benchmarks/bench_frozen_eval.py train --seed 0 [--override agent.lr=1e-3 ...]
    # the same on the recipe's default as it is (variants recipe_*, paired with recipe_default)
    python benchmarks/bench_frozen_eval.py train --base recipe --seed 0 --variant recipe_default
    # why the frozen real agent fails: off the object / on it but unsealable / sealable
    python benchmarks/bench_frozen_eval.py diagnose --run runs/bench_frozen_eval/seed0
    # the real cell's robot reset: bin picks that fail (objects that never come back)
    python benchmarks/bench_frozen_eval.py reset
    # the heuristic through the lite net's stride-2 / stride-4 Q-map (resolution as the limit?)
    python benchmarks/bench_frozen_eval.py bottleneck
    # finished runs' frozen agents and the baselines on shapes no agent trained on
    python benchmarks/bench_frozen_eval.py unseen --run runs/bench_frozen_eval/seed0-default ...
    # per object kind: is each policy's best pixel on each object sealable (ground truth)?
    python benchmarks/bench_frozen_eval.py kinds --run runs/bench_frozen_eval/seed0-default --start
    # the frozen real agents restricted to the cells where the cell's cup has room
    python benchmarks/bench_frozen_eval.py seal --run runs/bench_frozen_eval/seed0-default ...
    # where each greedy pick lands on a cell (ground truth): kind, rim play, pixels to a seal
    python benchmarks/bench_frozen_eval.py misses --run runs/bench_frozen_eval/seed0-default
    # cells with porous objects (pale, never seal): baselines, and runs trained with or without
    python benchmarks/bench_frozen_eval.py porous --baselines \
        --override +env.sim.porous_fraction=0.3 --override +env.real.porous_fraction=0.2
    python benchmarks/bench_frozen_eval.py porous --run runs/bench_frozen_eval/seed0-porous \
        --override +env.sim.porous_fraction=0.3 --override +env.real.porous_fraction=0.2
    # another reality gap: its runs (real cells only) and its baselines
    python benchmarks/bench_frozen_eval.py train --seed 0 --robots real --policies real \
        --override env.real.reality_gap=2 --variant gap_2
    python benchmarks/bench_frozen_eval.py baselines --override env.real.reality_gap=2 \
        --robots real --tag=-gap_2
    # merge what exists into benchmarks/results/frozen_eval.{json,md,png}, the reality-gap sweep
    # (csar_reality_gap.png) and the self-weight study (csar_self_weight.png)
    python benchmarks/bench_frozen_eval.py report

Cells: ``sim`` (SimUR5Env, the sim's object sets) and ``real`` (RealUR5Env over the realistic
simulated cell) x cubes / cylinders / novel shapes, 20 held-out scenes x 5 picks = 100 picks,
95 % Wilson intervals, per-scene spread and retry rates (csar_torchrl.training.evaluate).
Run it under ``nice -n 10`` on a shared machine; every part writes its own JSON so parts can
run in parallel and be merged by ``report``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from csar_torchrl.experiments import write_json
from csar_torchrl.experiments.frozen_eval import (
    FrozenEvalHook,
    cell_rim_radius,
    evaluate_cells,
    format_table,
    load_policy,
    plot_eval_table,
)
from csar_torchrl.experiments.studies import compose_csar_config, machine_info
from csar_torchrl.training.evaluate import make_baselines

sys.path.insert(0, str(Path(__file__).resolve().parent))
from frozen_eval_studies import (  # noqa: E402  (a sibling module of this script)
    exploration_study,
    format_by_kind,
    format_exploration,
    format_gap_parts,
    format_gap_sweep,
    format_misses,
    format_porous,
    format_recipe_pairs,
    format_recipe_sim0_vs_start,
    format_seal,
    format_self_weight,
    gap_parts_study,
    over_seeds,
    paired_differences,
    plot_gap_sweep,
    plot_self_weight,
    porous_study,
    reality_gap_sweep,
    recipe_sim0_vs_start,
    seal_study,
    self_weight_study,
)

REPO = Path(__file__).resolve().parents[1]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"
RESULTS = REPO / "benchmarks" / "results"
PARTS = RESULTS / "frozen_eval_parts"
#: the default before the flat-top-centre sim reward and the averaged deployed network: the
#: ablations measured then are paired against it, and the new default against it too
PREVIOUS_DEFAULT = "previous default (box-centre sim reward, last weights)"
POLICIES = "real,sim0,pretrained"
CELLS = dict(robots=("sim", "real"), object_sets=("cubes", "cylinders", "novel"),
             num_scenes=20, picks_per_scene=5)


#: The studies' reference config: every ``train`` and ``start`` part is trained on it plus its
#: own overrides (``--base reference``, the default), so each committed part's command still
#: reproduces it. It is the recipe's default until 2026-12-17: every agent explores uniformly
#: and the sims train on ``mixed``, the scenes they pre-train on. The recipe's default since is
#: the variant ``local_0.5_sims_hard`` (docs/results.md); ``--base recipe`` composes the
#: recipe's default as it is, for studies paired with its own runs (variants ``recipe_*``,
#: paired with ``recipe_default``: runs on one machine, from one pre-training).
REFERENCE = {"agent.explore_local_fraction": 0.0, "real_agent": {},
             "env.sim.object_set": "mixed", "pretrain.env_sim": {}}
#: the reference variant whose config is the recipe's default (``recipe_default``'s twin)
RECIPE_DEFAULT = "local_0.5_sims_hard"


def _cfg(overrides, base: str = "reference"):
    if base not in ("reference", "recipe"):
        raise ValueError(f"--base {base!r}: choose reference (the studies' config) or recipe.")
    return compose_csar_config(CSAR_CONFIG, preset="default", overrides=list(overrides),
                               replace=REFERENCE if base == "reference" else None)


def _finished_runs(paths) -> tuple[list[Path], object]:
    """Run folders and the config of the first (whose cells every policy is scored on)."""
    from omegaconf import OmegaConf

    runs = [Path(r) for r in paths]
    return runs, OmegaConf.load(runs[0] / "config.yaml")


def _start_agent(cfg, init_state):
    """An agent of the config's net holding the pre-trained start ``init_state``."""
    from csar_torchrl.experiments import build_agents
    from csar_torchrl.experiments.frozen_eval import make_eval_env
    from csar_torchrl.training import load_pretrained

    env = make_eval_env(cfg, "real", "cubes")
    (pre,) = build_agents(cfg, env.action_spec, 1)
    env.close()
    load_pretrained(pre, init_state)
    return pre


def _save_part(name: str, command: str, res: dict, **extra) -> None:
    """One part file of the report (the results, the command that made them), and the table."""
    write_json(PARTS / name, {"command": "python benchmarks/bench_frozen_eval.py " + command,
                              **extra, "results": res, "machine": machine_info()})
    print(format_table(res))


def baselines(args) -> None:
    cfg = _cfg(args.override)
    t0 = time.time()
    res = evaluate_cells(make_baselines(), cfg, progress=print,
                         **dict(CELLS, robots=tuple(args.robots.split(","))))
    write_json(PARTS / f"baselines{args.tag}.json", {
        "command": "python benchmarks/bench_frozen_eval.py baselines"
                   + "".join(f" --override {o}" for o in args.override)
                   + (f" --robots {args.robots} --tag={args.tag}" if args.tag else ""),
        "overrides": list(args.override),
        "results": res, "wall_time_s": time.time() - t0, "machine": machine_info()})
    print(format_table(res))


def train_run(args) -> None:
    from csar_torchrl.experiments import ensure_pretrained, train

    cfg = _cfg(args.override, args.base)
    torch.set_num_threads(1)
    if args.base == "recipe" and not args.variant.startswith("recipe_"):
        raise SystemExit("train --base recipe: name the variant recipe_<name> (the report pairs "
                         "those with recipe_default, the recipe's default trained the same way).")
    tag = f"seed{args.seed}" + (f"-{args.variant}" if args.variant else
                                 "" if not args.override else "-" + "-".join(args.override))
    run = Path(args.runs) / tag
    run.mkdir(parents=True, exist_ok=True)
    from omegaconf import OmegaConf

    (run / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    t0 = time.time()
    init_state, info = ensure_pretrained(cfg, float(cfg.pretrain.level))
    hook = FrozenEvalHook(cfg, run_dir=run, every=args.every, total_steps=int(cfg.total_steps),
                          robots=["real"] + (["sim0"] if str(cfg.strategy) != "sim_to_real"
                                             and int(cfg.num_sim) > 0 else []),
                          cells=["real"], object_sets=["cubes"],
                          num_scenes=20, picks_per_scene=5)
    summary = train(cfg, strategy=str(cfg.strategy), run_dir=run,
                    total_steps=int(cfg.total_steps), seed=args.seed, init_state=init_state,
                    extra_summary={"pretrained": info}, eval_hook=hook)
    # the final frozen agents and the pre-trained start, on every cell
    pre = _start_agent(cfg, init_state)
    wanted = args.policies.split(",")
    policies = {}
    if "real" in wanted:
        policies["csar real (frozen)"] = load_policy(run, "real")
    if "real-last" in wanted:  # the last weights where the run deploys an averaged network
        policies["csar real (frozen, last weights)"] = load_policy(run, "real", averaged=False)
    if "sim0" in wanted:
        policies["csar sim0 (frozen)"] = load_policy(run, "sim0")
    if "pretrained" in wanted:
        policies["pre-trained start"] = pre
    res = evaluate_cells(policies, cfg, progress=print,
                         **dict(CELLS, robots=tuple(args.robots.split(","))))
    write_json(PARTS / f"train-{tag}.json", {
        "command": "python benchmarks/bench_frozen_eval.py train --seed "
                   f"{args.seed}" + (" --base recipe" if args.base == "recipe" else "")
                   + "".join(f" --override {o}" for o in args.override)
                   + (f" --variant {args.variant}" if args.variant else "")
                   + (f" --policies {args.policies}" if args.policies != POLICIES else "")
                   + (f" --robots {args.robots}" if args.robots != "sim,real" else ""),
        "seed": args.seed, "overrides": list(args.override), "results": res, "base": args.base,
        **({"variant": args.variant} if args.variant else {}),
        "online_steps_to_threshold": summary["steps_to_threshold"],
        "online_final": summary["final_success"], "frozen_eval": summary["frozen_eval"],
        "frozen_history": hook.history, "pretrained": {k: v for k, v in info.items()},
        "wall_time_s": time.time() - t0, "machine": machine_info()})
    print(format_table(res))


def start(args) -> None:
    """The pre-trained start alone (no CSAR step), at the config's pre-training level."""
    from csar_torchrl.experiments import ensure_pretrained

    cfg = _cfg(args.override, args.base)
    init_state, info = ensure_pretrained(cfg, float(cfg.pretrain.level))
    pre = _start_agent(cfg, init_state)
    others = [o for o in args.override if not o.startswith("pretrain.level=")]
    name = f"pre-trained start, level {float(cfg.pretrain.level):.1f}" + "".join(
        f", {o}" for o in others)
    res = evaluate_cells({name: pre}, cfg, progress=print, **CELLS)
    _save_part(f"start-{float(cfg.pretrain.level):.1f}{args.tag}.json",
               "start" + (" --base recipe" if args.base == "recipe" else "")
               + "".join(f" --override {o}" for o in args.override)
               + (f" --tag={args.tag}" if args.tag else ""), res, pretrained=info)


def memory(args) -> None:
    """The frozen real agents of finished runs and the heuristic, greedy with failure memory."""
    runs, cfg = _finished_runs(args.run)
    policies = {f"csar real (frozen), {r.name}": load_policy(r, "real") for r in runs}
    policies.update(make_baselines(("heuristic",)))
    cells = dict(CELLS, robots=tuple(args.robots.split(",")))
    res = evaluate_cells(policies, cfg, avoid_failed_radius=args.radius, progress=print, **cells)
    _save_part(f"memory-r{args.radius:g}{args.tag}.json",
               f"memory --radius {args.radius:g} " + " ".join(f"--run {r}" for r in args.run), res,
               avoid_failed_radius=args.radius)


def d4(args) -> None:
    """Finished runs' frozen real agents with and without test-time D4 averaging."""
    runs, cfg = _finished_runs(args.run)
    policies = {}
    for r in runs:
        policies[f"csar real (frozen), {r.name}"] = load_policy(r, "real")
        policies[f"csar real (frozen) + D4 average, {r.name}"] = load_policy(r, "real",
                                                                              d4_average=True)
    res = evaluate_cells(policies, cfg, progress=print, **CELLS)
    _save_part(f"d4{args.tag}.json", "d4 " + " ".join(f"--run {r}" for r in args.run), res)


def qfilter(args) -> None:
    """Finished runs' frozen real agents acting on their Q-map as it is and filtered over a
    k x k window (``QMapFilter``), with the heuristic, on the same held-out scenes."""
    runs, cfg = _finished_runs(args.run)
    policies = {}
    for r in runs:
        policies[f"csar real (frozen), {r.name}"] = load_policy(r, "real")
        for k in (int(v) for v in args.kernels.split(",")):
            for mode in args.modes.split(","):
                policies[f"csar real (frozen) + {mode} {k}x{k}, {r.name}"] = load_policy(
                    r, "real", q_filter=k, q_filter_mode=mode, d4_average=args.d4)
    policies.update(make_baselines(("heuristic",)))
    cells = dict(CELLS, robots=tuple(args.robots.split(",")))
    res = evaluate_cells(policies, cfg, progress=print, **cells)
    _save_part(f"qfilter{args.tag}.json", "qfilter " + " ".join(f"--run {r}" for r in args.run)
               + f" --kernels {args.kernels} --modes {args.modes} --robots {args.robots}"
               + (" --d4" if args.d4 else ""), res)


def seal(args) -> None:
    """Finished runs' frozen real agents acting on their Q-map as it is and restricted to the
    cells where the cell's cup has room (``SealFilter``: its rim radius plus each margin), with
    the heuristic, on the same held-out scenes (``--seed-stream 1``: another set of them)."""
    runs, cfg = _finished_runs(args.run)
    if float(cfg.env.sim.heightmap_resolution) != float(cfg.env.real.heightmap_resolution):
        raise ValueError("seal: the sim and real cells' heightmap resolutions differ; the "
                         "filter reads the real robot's (load_policy).")

    def filtered(run, margin):
        return lambda env: load_policy(run, "real", seal_rim_radius=cell_rim_radius(env),
                                       seal_margin=margin)

    margins = [float(m) for m in args.margins.split(",")]
    policies = {}
    for r in runs:
        policies[f"csar real (frozen), {r.name}"] = load_policy(r, "real")
        for margin in margins:
            policies[f"csar real (frozen) + seal filter {margin * 1000:g} mm, {r.name}"] = \
                filtered(r, margin)
    for margin in margins:  # what the filter does alone: a uniformly random net behind it
        policies[f"random + seal filter {margin * 1000:g} mm"] = _random_sealed(margin)
    policies.update(make_baselines(("heuristic",)))
    cells = dict(CELLS, robots=tuple(args.robots.split(",")),
                 object_sets=tuple(args.object_sets.split(",")))
    res = evaluate_cells(policies, cfg, seed_stream=args.seed_stream, progress=print, **cells)
    agreement = seal_agreement(runs, cfg, margins, cells, args.seed_stream)
    _save_part(f"seal{args.tag}.json", "seal " + " ".join(f"--run {r}" for r in args.run)
               + f" --margins {args.margins} --robots {args.robots}"
               + f" --object-sets {args.object_sets}"
               + f" --seed-stream {args.seed_stream}", res, seed_stream=args.seed_stream,
               agreement_with_heuristic=agreement)


def porous(args) -> None:
    """Cells with porous objects (``--override +env.sim.porous_fraction=F`` and/or
    ``+env.real.porous_fraction=F``: pale objects no cup seals on, the same in depth): finished
    runs' frozen real agents (trained with porous objects or without) as they are and behind
    the seal filter, and with ``--baselines`` random, the depth heuristic, the oracle and a
    random Q map behind the filter; ``--memory r``: all greedy with failure memory."""
    cfg = _cfg(args.override)
    if not any(float(cfg.env[k].get("porous_fraction", 0.0)) > 0 for k in ("sim", "real")):
        raise SystemExit("porous: no porous cell; pass --override +env.sim.porous_fraction=0.3 "
                         "and/or --override +env.real.porous_fraction=0.2.")
    policies = dict(make_baselines()) if args.baselines else {}
    if args.baselines:
        policies["random + seal filter"] = _random_sealed(args.margin)
    for r in (Path(r) for r in args.run):
        trained = r.name.split("-", 1)[1] if "-" in r.name else "default"
        policies[f"csar real (frozen), trained: {trained}, {r.name}"] = load_policy(r, "real")
        policies[f"csar real (frozen) + seal filter, trained: {trained}, {r.name}"] = (
            lambda env, r=r: load_policy(r, "real", seal_rim_radius=cell_rim_radius(env),
                                         seal_margin=args.margin))
    cells = dict(CELLS, robots=tuple(args.robots.split(",")))
    res = evaluate_cells(policies, cfg, ground_truth=True, avoid_failed_radius=args.memory,
                         progress=print, **cells)
    _save_part(f"porous{args.tag}.json", "porous"
               + "".join(f" --override {o}" for o in args.override)
               + "".join(f" --run {r}" for r in args.run)
               + (" --baselines" if args.baselines else "")
               + f" --memory {args.memory:g} --margin {args.margin:g} --robots {args.robots}"
               + (f" --tag={args.tag}" if args.tag else ""),
               res, overrides=list(args.override), avoid_failed_radius=args.memory,
               seal_margin=args.margin)


class _UniformQ(torch.nn.Module):
    """A Q map of uniform noise: the seal filter's choice with no learning behind it (the
    evaluation seeds torch per scene, so it draws the same cells every time)."""

    def forward(self, color, depth):
        return torch.rand(depth.shape)


def _random_sealed(margin: float):
    from torchrl.data import Categorical

    from csar_torchrl.modules import SealFilter, make_q_actor

    def make(env):
        net = SealFilter(_UniformQ(), rim_radius=cell_rim_radius(env), margin=margin,
                         heightmap_resolution=float(env.workspace.resolution))
        h, w = env.workspace.shape
        return make_q_actor(net, action_spec=Categorical(h * w)).eval()
    return make


def seal_agreement(runs, cfg, margins, cells, seed_stream) -> dict:
    """How much of a seal-filtered pick is the net's: on the first pick of every held-out scene
    (the scenes are still the same for every policy there), the share of picks on the
    heuristic's cell and on its object (ground truth), of picks on the unfiltered net's cell,
    and of scenes where no cell had the room asked for (the filter kept the roomiest cells)."""
    from csar_torchrl.experiments.frozen_eval import make_eval_env
    from csar_torchrl.modules import DepthHeuristicPolicy, flat_top_distance
    from csar_torchrl.training.evaluate import cell_ground_truth, heldout_scene_seeds

    out = {}
    heuristic = DepthHeuristicPolicy()
    for robot in cells["robots"]:
        for object_set in cells["object_sets"]:
            cell = f"{robot}/{object_set}"
            env = make_eval_env(cfg, robot, object_set)
            try:
                truth, rim = cell_ground_truth(env), cell_rim_radius(env)
                plain = {r.name: load_policy(r, "real") for r in runs}
                filtered = {(r.name, m): load_policy(r, "real", seal_rim_radius=rim,
                                                     seal_margin=m)
                            for r in runs for m in margins}
                counts = {}
                for seed in heldout_scene_seeds(cells["num_scenes"], stream=seed_stream):
                    torch.manual_seed(seed)  # the scene evaluate_policy starts from
                    env.set_seed(seed)
                    td = env.reset()
                    h = int(heuristic(td.clone())["action"])
                    body_of = {int(i): b for b, (_, m) in truth.object_tops().items()
                               for i in np.flatnonzero(m)}
                    most_room = float(flat_top_distance(td["depth_heightmap"].numpy()).max()
                                      ) * float(env.workspace.resolution)
                    for r in runs:
                        a0 = int(plain[r.name](td.clone())["action"])
                        for m in margins:
                            a = int(filtered[(r.name, m)](td.clone())["action"])
                            c = counts.setdefault(f"{m * 1000:g} mm", np.zeros(5))
                            c += [a == h, body_of.get(a, -1) == body_of.get(h, -2), a == a0,
                                  most_room < rim + m, 1]
                out[cell] = {k: {"heuristic_cell": v[0] / v[4], "heuristic_object": v[1] / v[4],
                                 "unfiltered_cell": v[2] / v[4], "no_cell_with_room": v[3] / v[4],
                                 "picks": int(v[4])} for k, v in counts.items()}
                print(cell, out[cell])
            finally:
                env.close()
    return out


def bottleneck(args) -> None:
    """The depth heuristic through a stride-s Q-map: is the lite net's output resolution the
    limit? Its scores are average-pooled s x s and upsampled bilinearly as SuctionNet does."""
    import torch.nn.functional as F

    from csar_torchrl.modules import DepthHeuristicPolicy

    class Pooled(DepthHeuristicPolicy):
        def __init__(self, stride: int) -> None:
            super().__init__()
            self.stride = stride

        def forward(self, td):
            td = super().forward(td)
            v = td["action_value"]
            size = tuple(td["depth_heightmap"].shape[-2:])
            q = F.avg_pool2d(v.reshape(-1, 1, *size), self.stride)
            q = F.interpolate(q, size=size, mode="bilinear", align_corners=False).reshape(v.shape)
            td["action_value"], td["action"] = q, q.argmax(-1)
            return td

    def factory(stride: int):
        return lambda env: Pooled(stride)

    policies = {f"heuristic through a stride-{s} Q-map": factory(s) for s in (2, 4)}
    res = evaluate_cells(policies, _cfg([]), progress=print, **CELLS)
    _save_part("bottleneck.json", "bottleneck", res)


def unseen(args) -> None:
    """Finished runs' frozen agents and the baselines on shapes no agent trained on."""
    runs, cfg = _finished_runs(args.run)
    policies = {}
    for r in runs:
        for robot in args.robots_of_run.split(","):
            policies[f"csar {robot} (frozen), {r.name}"] = load_policy(r, robot)
    policies.update(make_baselines())
    res = evaluate_cells(policies, cfg, progress=print,
                         **dict(CELLS, object_sets=("unseen",)))
    _save_part(f"unseen{args.tag}.json", "unseen " + " ".join(f"--run {r}" for r in args.run)
               + f" --robots-of-run {args.robots_of_run}", res)


#: the components of the simulated real cell's reality gap, each switched off alone
GAP_PARTS = {
    "full": {},
    "no_calibration_error": {"extrinsic_translation_error": 0.0,
                             "extrinsic_rotation_error_deg": 0.0},
    "no_lens_distortion": {"distortion": [0.0, 0.0, 0.0, 0.0, 0.0]},
    "no_depth_noise": {"depth_noise_base": 0.0, "depth_noise_quadratic": 0.0,
                       "missing_fraction": 0.0},
    "no_colour_change": {"color_gain_std": 0.0, "color_offset_std": 0.0,
                         "lighting_gradient": 0.0, "brightness_jitter": 0.0},
    "sim_seal_rule": {"seal_strictness": 0.0},
    "no_gap": {"scale": 0.0},
}


def gap_parts(args) -> None:
    """Finished runs' frozen real agents and the heuristic on the real cell with one component
    of its reality gap switched off at a time: which part of the cell costs the learned policy
    its picks (no retraining)."""
    from omegaconf import OmegaConf

    runs, cfg = _finished_runs(args.run)
    policies = {f"csar real (frozen), {r.name}": load_policy(r, "real") for r in runs}
    policies.update(make_baselines(("heuristic",)))
    out = {}
    for part in args.parts.split(","):
        gap = {"_target_": "csar_torchrl.envs.real.simulated.gap.RealityGap",
               "scale": float(cfg.env.real.get("reality_gap", 1.0)), **GAP_PARTS[part]}
        part_cfg = OmegaConf.merge(cfg, {"env": {"real": {"reality_gap": gap}}})
        res = evaluate_cells(policies, part_cfg, progress=print,
                             **dict(CELLS, robots=("real",), object_sets=tuple(
                                 args.object_sets.split(","))))
        out[part] = res
        print(part)
        print(format_table(res))
    write_json(PARTS / f"gap_parts{args.tag}.json", {
        "command": "python benchmarks/bench_frozen_eval.py gap-parts "
                   + " ".join(f"--run {r}" for r in args.run)
                   + f" --parts {args.parts} --object-sets {args.object_sets}",
        "gap_parts": {k: GAP_PARTS[k] for k in out}, "results": out,
        "machine": machine_info()})


def kinds(args) -> None:
    """Per object kind: does the policy's best pixel on each object lie where the cup seals?

    On each held-out scene (fresh, before any pick) every object's top cells and the sealable
    cells come from the simulated world (GroundTruthOracle); a policy's choice on an object is
    its highest-valued pixel among that object's cells. This separates "the Q-map ranks the
    objects badly" from "it aims at the wrong spot of an object" (a stepped block's step edge).
    """
    from csar_torchrl.experiments.frozen_eval import HELDOUT_SEED_BASE, make_eval_env
    from csar_torchrl.modules import DepthHeuristicPolicy
    from csar_torchrl.training.evaluate import cell_ground_truth

    if args.run:
        runs, cfg = _finished_runs(args.run)
    elif args.start:  # the pre-trained start of the default config with --override alone
        runs, cfg = [], _cfg(args.override)
    else:
        raise SystemExit("kinds needs --run RUN (finished runs), or --start [--override K=V]")
    policies = {f"csar {robot} (frozen), {r.name}": load_policy(r, robot)
                for r in runs for robot in args.robots_of_run.split(",")}
    if args.start:  # the runs' pre-trained start (the cached pre-training of their config)
        from csar_torchrl.experiments import ensure_pretrained

        pre = _start_agent(cfg, ensure_pretrained(cfg, float(cfg.pretrain.level))[0])
        others = "" if runs else "".join(f", {o}" for o in args.override
                                         if not o.startswith("pretrain.level="))
        policies[f"pre-trained start, level {float(cfg.pretrain.level):.1f}{others}"] = (
            lambda td: pre.act(td, explore=False))
    policies["heuristic"] = DepthHeuristicPolicy()
    counts: dict[str, dict[str, dict[str, list[int]]]] = {}
    for robot in args.robots.split(","):
        for sc in range(args.scenes):
            env = make_eval_env(cfg, robot, args.object_set, seed=HELDOUT_SEED_BASE + sc)
            td = env.reset()
            truth = cell_ground_truth(env)
            ok, tops = truth.sealable(), truth.object_tops()
            for name, pol in policies.items():
                with torch.no_grad():
                    q = pol(td.clone())["action_value"].reshape(ok.shape).float().numpy()
                for kind, mask in tops.values():
                    best = np.unravel_index(np.argmax(np.where(mask, q, -np.inf)), ok.shape)
                    c = counts.setdefault(name, {}).setdefault(f"{robot}/{args.object_set}",
                                                               {}).setdefault(kind, [0, 0])
                    c[0] += int(ok[best])
                    c[1] += 1
            env.close()
    res = {name: {cell: {kind: {"sealable": k, "objects": n, "rate": k / n}
                         for kind, (k, n) in sorted(by_kind.items())}
                  for cell, by_kind in cells.items()} for name, cells in counts.items()}
    for name, cells in res.items():
        for cell, by_kind in cells.items():
            print(f"{name:<48} {cell:<12} " + "  ".join(
                f"{kind} {v['sealable']}/{v['objects']}" for kind, v in by_kind.items()))
    write_json(PARTS / f"kinds{args.tag}.json", {
        "command": "python benchmarks/bench_frozen_eval.py kinds "
                   + " ".join(f"--run {r}" for r in args.run or [])
                   + "".join(f" --override {o}" for o in args.override)
                   + f" --robots-of-run {args.robots_of_run} --robots {args.robots}"
                   + f" --object-set {args.object_set} --scenes {args.scenes}"
                   + (" --start" if args.start else "")
                   + (f" --tag={args.tag}" if args.tag else ""),
        "results": res, "machine": machine_info()})


def diagnose(args) -> None:
    from omegaconf import OmegaConf

    run = Path(args.run)
    cfg = OmegaConf.load(run / "config.yaml")
    policies = {"csar real (frozen)": load_policy(run, "real"),
                **make_baselines(("heuristic",))}
    res = evaluate_cells(policies, cfg, robots=("real",), object_sets=CELLS["object_sets"],
                         num_scenes=CELLS["num_scenes"], picks_per_scene=CELLS["picks_per_scene"],
                         ground_truth=True, progress=print)
    keys = ("success", "retry_share", "failures_off_object", "failures_unsealable_on_object",
            "failures_sealable")
    for name, row in res.items():
        for cell, s in row.items():
            print(name, cell, {k: s[k] for k in keys})
    write_json(PARTS / f"diagnose-{run.name}.json", {
        "command": f"python benchmarks/bench_frozen_eval.py diagnose --run {args.run}",
        "results": res, "machine": machine_info()})


def misses(args) -> None:
    """Where the frozen greedy picks on one cell land, from ground truth, per object kind.

    Each pick of the held-out scenes (as ``evaluate_policy`` picks them) gets the object kind
    under its pixel, the rim's play there (``PyBulletWorld.top_edge_distance`` minus the
    cell's rim radius: negative when the rim overhangs an edge), the best play that object
    offers, and the distance in pixels to the nearest cell the cell's cup seals on, on that
    object; and whether it repeats a failed pixel of an unchanged scene.
    """
    from csar_torchrl.experiments.frozen_eval import make_eval_env
    from csar_torchrl.modules import DepthHeuristicPolicy
    from csar_torchrl.training.evaluate import act_greedy, cell_ground_truth, heldout_scene_seeds

    runs, cfg = _finished_runs(args.run)
    policies = {f"csar real (frozen), {r.name}": load_policy(r, "real") for r in runs}
    policies["heuristic"] = DepthHeuristicPolicy()
    out: dict[str, dict] = {}
    for name, pol in policies.items():
        env = make_eval_env(cfg, args.robot, args.object_set)
        truth = cell_ground_truth(env)
        world, ws, rim = truth._world, env.workspace, truth._seal.rim_radius
        w = ws.shape[1]
        picks = []
        for seed in heldout_scene_seeds(CELLS["num_scenes"]):
            env.set_seed(seed)
            td, failed = env.reset(), set()
            for _ in range(CELLS["picks_per_scene"]):
                td = act_greedy(pol, td)
                action = int(td["action"])
                i, j = divmod(action, w)
                tops, sealable = truth.object_tops(), truth.sealable()
                body = next((b for b, (_, m) in tops.items() if m[i, j]), None)
                pick = {"retry": action in failed, "kind": None}
                if body is not None:
                    kind, mask = tops[body]
                    ii, jj = np.nonzero(mask)
                    play = world.top_edge_distance(body, ws.pixel_to_world(ii, jj)[:, :2]) - rim
                    here = play[(ii == i) & (jj == j)]
                    si, sj = np.nonzero(sealable & mask)
                    pick.update(kind=kind, play_mm=float(here[0]) * 1e3,
                                best_play_mm=float(play.max()) * 1e3,
                                px_to_sealable=float(np.hypot(si - i, sj - j).min())
                                if len(si) else None)
                step, td = env.step_and_maybe_reset(td)
                pick["success"] = bool(step["next", "suction_success"].reshape(-1)[0])
                if pick["success"] or bool(step["next", "done"].reshape(-1)[0]):
                    failed.clear()
                else:
                    failed.add(action)
                picks.append(pick)
        env.close()
        by_kind = {}
        for kind in sorted({str(p["kind"]) for p in picks}):
            ps = [p for p in picks if str(p["kind"]) == kind]
            fails = [p for p in ps if not p["success"]]
            near = [p for p in fails if p.get("px_to_sealable") is not None
                    and p["px_to_sealable"] <= 1.0]
            by_kind[kind] = {
                "picks": len(ps), "failures": len(fails),
                "failures_repeated": sum(p["retry"] for p in fails),
                "failures_within_1px_of_sealable": len(near),
                "success_play_mm_mean": float(np.mean([p["play_mm"] for p in ps
                                                       if p["success"] and "play_mm" in p]
                                                      or [np.nan])),
                "failure_play_mm": [round(p["play_mm"], 1) for p in fails if "play_mm" in p]}
            print(name, kind, by_kind[kind])
        out[name] = {"success": float(np.mean([p["success"] for p in picks])),
                     "by_kind": by_kind, "picks": picks}
    write_json(PARTS / f"misses-{args.robot}-{args.object_set}{args.tag}.json", {
        "command": "python benchmarks/bench_frozen_eval.py misses " + " ".join(
            f"--run {r}" for r in args.run) + f" --robot {args.robot} --object-set "
        f"{args.object_set}" + (f" --tag={args.tag}" if args.tag else ""),
        "results": out, "machine": machine_info()})


def reset_count(args) -> None:
    """8 cells x 4 episodes: 5 picks at the true object centres, then the robot's reset."""
    from csar_torchrl.envs.heightmap import Workspace
    from csar_torchrl.envs.real import RealUR5Env, SimulatedHardware

    ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
    out = {}
    for oset in ("cubes", "cylinders", "novel"):
        put = fail = 0
        for seed in range(8):
            hw = SimulatedHardware(ws, camera_resolution=(320, 180), num_objects=6,
                                   object_set=oset, seed=seed)
            env = RealUR5Env.fast(hardware=hw, num_objects=6, max_steps=None,
                                  max_consecutive_failures=None)
            td = env.reset()
            for _ in range(4):
                for b in hw.cell.world.objects_in_workspace()[:5]:
                    i, j = ws.world_to_pixel(*hw.cell.world.object_position(b)[:2])
                    td["action"] = torch.tensor(int(i) * 64 + int(j))
                    td = env.step(td)["next"]
                in_bin = env.backend.num_objects - env.backend.object_count()
                f0 = env.backend.bin_pick_failures
                td = env.reset()
                put += in_bin
                fail += env.backend.bin_pick_failures - f0
            env.close()
        out[oset] = {"bin_picks": put, "failures": fail}
        print(f"{oset}: {fail} of {put} bin picks failed")
    write_json(PARTS / "reset.json", {"command": "python benchmarks/bench_frozen_eval.py reset",
                                      "results": out, "machine": machine_info()})


SUMMARY_ROWS = (  # (label, key in the report's over-seeds summary or its table)
    ("depth heuristic", "heuristic"),
    ("ground-truth oracle", "oracle"),
    ("pre-trained start", "pre-trained start, default"),
    ("CSAR real, default", "csar real (frozen), default"),
    ("CSAR real, last weights", "csar real (frozen, last weights), default"),
    ("CSAR real, previous default", f"csar real (frozen), {PREVIOUS_DEFAULT}"),
    ("CSAR real, 1 sim agent", "csar real (frozen), num_sim_1"),
    ("CSAR real, 5 sim agents", "csar real (frozen), num_sim_5"),
    ("CSAR real, pre-training 0.3", "csar real (frozen), pretrain_0.3"),
    ("CSAR real, pre-training 0.7", "csar real (frozen), pretrain_0.7"),
    ("sim-to-real (real alone)", "csar real (frozen), sim_to_real"),
)


def plot_summary(over_seeds: dict, table: dict, path: Path) -> Path:
    """Grouped bars per cell: the mean over seeds of each variant, whiskers to its worst and
    best seed (the baselines: one evaluation, no whiskers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = ["real/cubes", "real/cylinders", "real/novel", "sim/cubes", "sim/cylinders",
             "sim/novel"]
    rows = [(label, key) for label, key in SUMMARY_ROWS if key in over_seeds or key in table]
    fig, ax = plt.subplots(figsize=(12, 4.6), dpi=110)
    width = 0.8 / max(len(rows), 1)
    for k, (label, key) in enumerate(rows):
        mean, lo, hi = [], [], []
        for c in cells:
            if key in over_seeds and c in over_seeds[key]:
                v = over_seeds[key][c]
                mean.append(v["mean"]), lo.append(v["min"]), hi.append(v.get("max", v["mean"]))
            elif key in table and c in table[key]:
                r = table[key][c]["success"]
                mean.append(r), lo.append(r), hi.append(r)
            else:
                mean.append(np.nan), lo.append(np.nan), hi.append(np.nan)
        mean, lo, hi = map(np.asarray, (mean, lo, hi))
        n = len(next(iter(over_seeds[key].values()))["seeds"]) if key in over_seeds else 1
        x = np.arange(len(cells)) + (k - (len(rows) - 1) / 2) * width
        err = [np.clip(mean - lo, 0, None), np.clip(hi - mean, 0, None)]  # float rounding
        ax.bar(x, mean, width, yerr=err, capsize=2,
               label=label + (f" ({n} seeds)" if n > 1 else ""))
    ax.axhline(0.8, color="k", ls="--", lw=0.8)
    ax.set_xticks(np.arange(len(cells)), cells)
    ax.set(ylabel="frozen greedy success", ylim=(0, 1.05),
           title="mean over seeds; whiskers: worst and best seed")
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def report(args) -> None:
    parts = {p.stem: json.loads(p.read_text()) for p in sorted(PARTS.glob("*.json"))}
    if not parts:
        raise SystemExit(f"no parts in {PARTS}; run `baselines` and/or `train` first.")
    reset = parts.pop("reset", None)  # counts, not a policy table
    unseen_parts = {k: parts.pop(k) for k in list(parts) if k.startswith("unseen")}
    diagnoses = {k: parts.pop(k) for k in list(parts) if k.startswith("diagnose-")}
    misses_parts = {k: parts.pop(k) for k in list(parts) if k.startswith("misses-")}
    seal = seal_study({k: parts.pop(k) for k in list(parts) if k.startswith("seal")})
    porous_cells = porous_study({k: parts.pop(k) for k in list(parts) if k.startswith("porous")})
    by_kind = {pol: row for k in [k for k in parts if k.startswith("kinds")]
               for pol, row in parts.pop(k)["results"].items()}
    table: dict[str, dict] = {}
    gap_parts = gap_parts_study({k: parts.pop(k) for k in list(parts)
                                 if k.startswith("gap_parts")})
    for k in ("baselines", "bottleneck", "d4", *sorted(k for k in parts if k.startswith("start-")),
              *sorted(k for k in parts if k.startswith("qfilter"))):
        if k in parts:
            table.update(parts[k]["results"])
    for k in [k for k in parts if k.startswith("memory-")]:
        for pol, row in parts[k]["results"].items():
            table[f"{pol}, failure memory r={parts[k]['avoid_failed_radius']}"] = row
    runs = {k: v for k, v in parts.items() if k.startswith("train-")}
    # per-variant mean over seeds of the frozen agents' success
    variants: dict[str, list] = {}
    for p in runs.values():
        key = p.get("variant") or " ".join(p["overrides"]) or "default"
        variants.setdefault(key, []).append(p)
        for pol, row in p["results"].items():
            table[f"{pol}, {key}, seed {p['seed']}"] = row
    seeds_summary = {}
    for key, ps in variants.items():
        for pol in dict.fromkeys(pol for p in ps for pol in p["results"]):
            cells = next(p["results"][pol] for p in ps if pol in p["results"])
            seeds_summary[f"{pol}, {key}"] = {c: over_seeds(ps, pol, c) for c in cells}
        seeds_summary[f"frozen steps to 80 % (real/cubes), {key}"] = {
            str(p["seed"]): p["frozen_eval"]["steps_to_threshold"]["real"].get("real/cubes")
            for p in ps}
        seeds_summary[f"online steps to 80 %, {key}"] = {
            str(p["seed"]): p["online_steps_to_threshold"].get("real") for p in ps}
    previous = tuple(k for k in variants if k.startswith("previous default"))
    # other reality gaps are other cells: they are paired with their own sim-to-real, below;
    # runs on porous objects are scored on porous cells (the `porous` part)
    # runs on the recipe's default (--base recipe) are paired among themselves, below
    recipe = tuple(k for k in variants if k.startswith("recipe_"))
    other_cells = previous + recipe + tuple(k for k in variants
                                            if k.startswith(("gap_", "porous")))
    # recipe_<name> minus recipe_default: the same machine, the same start; recipe_default
    # minus its reference twin: the same config, trained anew (on another CPU, if so)
    recipe_paired = {pol: {**paired_differences(
        variants, policy=pol, baseline="recipe_default",
        only=tuple(k for k in recipe if k != "recipe_default")),
        **paired_differences(variants, policy=pol, baseline=RECIPE_DEFAULT,
                             only=("recipe_default",))}
        for pol in ("csar real (frozen)", "csar sim0 (frozen)")}
    paired = {**paired_differences(variants, only=tuple(k for k in variants
                                                        if k not in other_cells)),
              **paired_differences(variants, baseline=PREVIOUS_DEFAULT,
                                   only=previous + ("default",)),
              **{k: v for d in recipe_paired.values() for k, v in d.items()}}
    # the averaged network against the last weights of the same runs
    lw = "csar real (frozen, last weights)"
    with_last = [p for p in variants.get("default", []) if lw in p["results"]]
    if with_last:
        last = [{**p, "results": {"csar real (frozen)": p["results"][lw]}} for p in with_last]
        paired.update(paired_differences({"default, last weights": last,
                                          "default": variants["default"]}))
        # the sim reward's change alone: both deploy their last weights
        paired.update(paired_differences({"default, last weights": last,
                                          PREVIOUS_DEFAULT: variants.get(PREVIOUS_DEFAULT, [])},
                                         baseline=PREVIOUS_DEFAULT))
    recipe_starts = recipe_sim0_vs_start(variants, parts)
    unseen_table = {pol: row for p in unseen_parts.values() for pol, row in p["results"].items()}
    sweep, self_weight = reality_gap_sweep(variants, parts), self_weight_study(variants)
    exploration = exploration_study(variants, parts)
    md = format_table(table)
    if by_kind:
        md += ("\n\nBest pixel on each object sealable, by object kind (fresh scenes):\n\n"
               + format_by_kind(by_kind))
    if sweep:
        md += "\n\nReality-gap sweep (frozen real agent):\n\n" + format_gap_sweep(sweep)
        plot_gap_sweep(sweep, RESULTS / "csar_reality_gap.png")
    if self_weight["grid"]:
        md += ("\n\nSelf-weight study (N sim agents, the real robot's own weight w; "
               "* Metropolis):\n\n" + format_self_weight(self_weight))
        plot_self_weight(self_weight, RESULTS / "csar_self_weight.png")
    if exploration["rows"]:
        md += ("\n\nExploration and the sims' training scenes (frozen real agent on the real "
               "cell, sim0 on the sim cells):\n\n" + format_exploration(exploration))
    if recipe:
        md += ("\n\nStudies on the recipe's default (--base recipe), paired by seed with "
               f"recipe_default (and recipe_default with its reference twin {RECIPE_DEFAULT}):"
               "\n\n" + format_recipe_pairs(recipe_paired)
               + "\n\nTheir sim0 against its pre-trained start (the same machine's):\n\n"
               + format_recipe_sim0_vs_start(recipe_starts))
    if gap_parts:
        md += ("\n\nThe real cell with one component of its reality gap switched off (frozen "
               "agents of finished runs, no retraining):\n\n" + format_gap_parts(gap_parts))
    if misses_parts:
        md += ("\n\nWhere the greedy picks land (ground truth, per object kind):\n\n"
               + format_misses(misses_parts))
    if seal:
        md += ("\n\nThe frozen real agents restricted to the cells where the cup has room "
               "(SealFilter):\n\n" + format_seal(seal))
    if porous_cells:
        md += ("\n\nCells with porous objects (pale, never seal; the same in depth):\n\n"
               + format_porous(porous_cells))
    if unseen_table:
        md += "\n\nShapes no agent trained on (crosses, T-shapes):\n\n" + format_table(unseen_table)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "frozen_eval.md").write_text(md + "\n")
    write_json(RESULTS / "frozen_eval.json", {
        "commands": {k: v.get("command") for k, v in parts.items()}, "table": table,
        "over_seeds": seeds_summary, "paired_vs_default": paired, "reset_from_bin": reset,
        "failure_diagnosis": diagnoses, "unseen_shapes": unseen_table,
        "misses": {k: {pol: {kk: vv for kk, vv in r.items() if kk != "picks"}
                       for pol, r in v["results"].items()} for k, v in misses_parts.items()},
        "reality_gap_sweep": sweep, "self_weight_study": self_weight,
        "exploration_study": exploration, "recipe_studies": {
            "paired": recipe_paired, "sim0_minus_start": recipe_starts},
        "seal_filter": seal, "porous_cells": porous_cells,
        "gap_parts": gap_parts,
        "best_pixel_sealable_by_kind": by_kind,
        "parts": parts,
        "machine": machine_info()})
    plot_eval_table(table, RESULTS / "frozen_eval.png")
    plot_summary(seeds_summary, table, RESULTS / "frozen_eval_summary.png")
    print(md)
    print(json.dumps(seeds_summary, indent=1))
    for name, cells in paired.items():
        print(name)
        for c, d in cells.items():
            print(f"  {c:<16} {d['diff']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}] "
                  f"seeds {d['seeds']}")


def _add_base_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--base", choices=("reference", "recipe"), default="reference",
                        help="reference: the studies' config (REFERENCE, the recipe's default "
                             "until 2026-12-17); recipe: the recipe's default as it is")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("baselines")
    b.add_argument("--override", action="append", default=[])
    b.add_argument("--robots", default="sim,real", help="the cells' env kinds")
    b.add_argument("--tag", default="", help="suffix of the part file (e.g. another reality gap)")
    t = sub.add_parser("train")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--every", type=int, default=50)
    t.add_argument("--robots", default="sim,real", help="the final table's env kinds")
    t.add_argument("--policies", default=POLICIES,
                   help="which frozen policies the final table evaluates (the pre-trained start "
                        "is the same for every seed of one pre-training)")
    t.add_argument("--runs", default=str(REPO / "runs" / "bench_frozen_eval"))
    t.add_argument("--override", action="append", default=[])
    _add_base_argument(t)
    t.add_argument("--variant", default="",
                   help="name of the config variant: the run folder, the part file and the "
                        "report's row label (default: the overrides; the report calls a run "
                        "without overrides 'default': the reference config)")
    d = sub.add_parser("diagnose")
    d.add_argument("--run", required=True)
    m = sub.add_parser("memory")
    m.add_argument("--run", action="append", required=True)
    m.add_argument("--radius", type=float, default=2)
    m.add_argument("--robots", default="real")
    m.add_argument("--tag", default="", help="suffix of the part file (several run sets)")
    gp = sub.add_parser("gap-parts")
    gp.add_argument("--run", action="append", required=True)
    gp.add_argument("--parts", default=",".join(GAP_PARTS))
    gp.add_argument("--object-sets", default="novel")
    gp.add_argument("--tag", default="", help="suffix of the part file")
    se = sub.add_parser("seal")
    se.add_argument("--run", action="append", required=True)
    se.add_argument("--margins", default="0", help="room beyond the rim, metres, e.g. 0,0.003")
    se.add_argument("--robots", default="sim,real")
    se.add_argument("--object-sets", default="cubes,cylinders,novel")
    se.add_argument("--seed-stream", type=int, default=0,
                    help="0: the held-out scenes of every table; 1: another set (to choose on)")
    se.add_argument("--tag", default="", help="suffix of the part file")
    qf = sub.add_parser("qfilter")
    qf.add_argument("--run", action="append", required=True)
    qf.add_argument("--kernels", default="3")
    qf.add_argument("--modes", default="min,mean")
    qf.add_argument("--robots", default="real")
    qf.add_argument("--d4", action="store_true", help="filter the D4-averaged map")
    qf.add_argument("--tag", default="", help="suffix of the part file")
    po = sub.add_parser("porous")
    po.add_argument("--override", action="append", default=[],
                    help="the cells, e.g. +env.sim.porous_fraction=0.3")
    po.add_argument("--run", action="append", default=[])
    po.add_argument("--baselines", action="store_true")
    po.add_argument("--memory", type=float, default=0, help="failure-memory radius, cells")
    po.add_argument("--margin", type=float, default=0.0035, help="seal filter margin, metres")
    po.add_argument("--robots", default="sim,real")
    po.add_argument("--tag", default="", help="suffix of the part file")
    sub.add_parser("bottleneck")
    st = sub.add_parser("start")
    _add_base_argument(st)
    st.add_argument("--override", action="append", default=[])
    st.add_argument("--tag", default="", help="suffix of the part file (other overrides)")
    d4p = sub.add_parser("d4")
    d4p.add_argument("--run", action="append", required=True)
    d4p.add_argument("--tag", default="")
    u = sub.add_parser("unseen")
    u.add_argument("--run", action="append", required=True)
    u.add_argument("--robots-of-run", default="real", help="whose frozen agents, e.g. real,sim0")
    u.add_argument("--tag", default="", help="suffix of the part file (several run sets)")
    k = sub.add_parser("kinds")
    k.add_argument("--run", action="append", default=[])
    k.add_argument("--override", action="append", default=[],
                   help="config overrides (with --start and no --run: that start alone)")
    k.add_argument("--robots-of-run", default="real,sim0")
    k.add_argument("--robots", default="sim,real", help="the cells' env kinds")
    k.add_argument("--object-set", default="novel")
    k.add_argument("--scenes", type=int, default=12)
    k.add_argument("--tag", default="", help="suffix of the part file")
    k.add_argument("--start", action="store_true", help="also the runs' pre-trained start")
    ms = sub.add_parser("misses")
    ms.add_argument("--run", action="append", required=True)
    ms.add_argument("--robot", default="real", help="the cell's env kind")
    ms.add_argument("--object-set", default="novel")
    ms.add_argument("--tag", default="", help="suffix of the part file")
    sub.add_parser("reset")
    sub.add_parser("report")
    args = p.parse_args()
    torch.set_num_threads(1)
    {"baselines": baselines, "train": train_run, "diagnose": diagnose,
     "reset": reset_count, "report": report, "memory": memory, "unseen": unseen,
     "bottleneck": bottleneck, "d4": d4, "start": start, "kinds": kinds,
     "gap-parts": gap_parts, "qfilter": qfilter, "misses": misses, "seal": seal,
     "porous": porous}[args.cmd](args)


if __name__ == "__main__":
    main()

"""Does stepping the envs of a CSAR iteration in parallel threads help? (3 sim + 1 real, 64x64)

    python benchmarks/bench_csar_envs.py [--steps 30]

Times (a) the env part alone (4 envs: 3 SimUR5Env + 1 RealUR5Env over simulated hardware) and
(b) whole CSAR iterations (default csar config), serial vs one thread per env
(``parallel_envs=true``). Writes benchmarks/results/csar_parallel_envs.json.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch
from omegaconf import OmegaConf

from csar_torchrl.experiments import build_agents, build_envs, write_json
from csar_torchrl.experiments.recipe_config import compose_recipe_config
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.training import CSARLoop
from csar_torchrl.training.strategies import robot_layout
from csar_torchrl.training.topology import make_topology

REPO = Path(__file__).resolve().parents[1]


def _time_envs(envs, steps, pool):
    tds = [e.reset() for e in envs]
    t0 = time.perf_counter()
    for _ in range(steps):
        acts = [e.rand_action(td) for e, td in zip(envs, tds, strict=True)]
        if pool is None:
            res = [e.step_and_maybe_reset(td) for e, td in zip(envs, acts, strict=True)]
        else:
            res = list(pool.map(lambda e, td: e.step_and_maybe_reset(td), envs, acts))
        tds = [r[1] for r in res]
    return (time.perf_counter() - t0) / steps


def _time_loop(cfg, steps, parallel):
    from csar_torchrl.consensus import ConsensusMixer

    layout = robot_layout("sim_and_real", 3)
    envs = build_envs(cfg, layout.names)
    agents = build_agents(cfg, envs[0].action_spec, layout.num_agents)
    mixer = ConsensusMixer([a.net for a in agents], make_topology("star", 4))
    loop = CSARLoop(agents, envs=envs, names=layout.names, mixer=mixer, parallel_envs=parallel)
    loop.reset(0)
    loop.step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        loop.step()
    dt = (time.perf_counter() - t0) / steps
    loop.close()
    return dt


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=30)
    args = p.parse_args()
    torch.set_num_threads(1)
    cfg = compose_recipe_config(REPO / "recipes" / "config" / "csar")
    envs = build_envs(cfg, robot_layout("sim_and_real", 3).names)
    res = {"envs_serial_s": _time_envs(envs, args.steps, None)}
    with ThreadPoolExecutor(len(envs)) as pool:
        res["envs_threads_s"] = _time_envs(envs, args.steps, pool)
    for e in envs:
        e.close()
    res["iteration_serial_s"] = _time_loop(cfg, args.steps, False)
    res["iteration_threads_s"] = _time_loop(cfg, args.steps, True)
    out = {"per_step": res, "steps": args.steps, "config": OmegaConf.to_container(
        cfg.env, resolve=True), "machine": machine_info()}
    path = write_json(REPO / "benchmarks" / "results" / "csar_parallel_envs.json", out)
    print({k: round(v, 4) for k, v in res.items()}, "->", path)


if __name__ == "__main__":
    main()

"""Speed of one 4-agent CSAR iteration, fp32 vs bf16, at the paper's size and the default size.

For each size, two :class:`~csar_torchrl.training.CSARLoop` runs are built side by side (the same
4 SimUR5Env cells, star topology with Metropolis weights, CTA order), one with
``precision="fp32"`` and one with ``precision="bf16"``, and their iterations are timed
*interleaved* (fp32, bf16, fp32, bf16, ...) so both see the same machine load; medians are
reported with the spread. Each iteration is broken down by instrumenting the loop's own calls:

- ``act``: the 4 agents' epsilon-greedy forwards (``agent.act``);
- ``env``: the 4 picks (``SimUR5Env`` step and reset, kinematic motion, orthographic camera);
- ``backward``: newest + replayed batch, TD loss, backward (``agent.backward``);
- ``mix``: the consensus step (``ConsensusMixer.mix``);
- ``step``: optimizer steps, priority and target updates (``agent.optimizer_step``);
- ``other``: the rest of the iteration (``agent.add``, bookkeeping).

Also timed: one agent step as in the issue (``act`` + ``add`` + ``train_step`` on the newest + 4
replayed transitions), and acting for M agents as a Python loop vs one ``torch.func.vmap`` over
the agents' stacked parameters. A ``torch.profiler`` table of one paper-size agent step per
precision is written next to the JSON.

    python benchmarks/bench_iteration.py [--reps 3] [--threads 1] [--sizes paper default]

Writes benchmarks/results/bench_iteration.json and bench_iteration_profile_{fp32,bf16}.txt.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import time
from collections import defaultdict
from pathlib import Path

import torch
from bench_common import transition
from tensordict import TensorDict
from torchrl.data import Categorical

from csar_torchrl.consensus import ConsensusMixer
from csar_torchrl.envs import SimUR5Env
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.modules import InferenceCopy, SuctionNet, bf16_support
from csar_torchrl.training import AgentConfig, CSARLoop, PixelDQNAgent
from csar_torchrl.training.topology import make_topology

RESULTS = Path(__file__).resolve().parent / "results"
PRECISIONS = ("fp32", "bf16")
M = 4
# name -> (net kwargs, heightmap size, replayed transitions per step)
SIZES = {
    "paper": (dict(variant="paper"), 224, 4),                 # 2x ResNet-18 on 448x448 input
    "default": (dict(variant="lite"), 64, 8),                 # recipes/config/csar/config.yaml
}


def stats(xs: list[float]) -> dict:
    return {"median_s": statistics.median(xs), "min_s": min(xs), "max_s": max(xs),
            "reps": len(xs)}


class Breakdown:
    """Wraps bound methods so that each call adds its wall time to a named bucket."""

    def __init__(self) -> None:
        self.t: dict[str, float] = defaultdict(float)

    def wrap(self, obj, method: str, bucket: str) -> None:
        fn = getattr(obj, method)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.t[bucket] += time.perf_counter() - t0

        setattr(obj, method, timed)


def make_env(size: int, seed: int) -> SimUR5Env:
    return SimUR5Env(heightmap_size=size, heightmap_resolution=0.448 / size,
                     camera="orthographic", motion="kinematic", num_objects=10, seed=seed)


def make_loop(size_name: str, precision: str) -> tuple[CSARLoop, Breakdown]:
    net_kw, size, batch = SIZES[size_name]
    envs = [make_env(size, i) for i in range(M)]
    torch.manual_seed(0)  # the same initial weights for both precisions
    agents = [PixelDQNAgent(SuctionNet(**net_kw, heightmap_size=size),
                            action_spec=envs[0].action_spec, config=AgentConfig(
                                batch_size=batch, replay_capacity=300, lr=1e-3,
                                reward_scale=5e-4, precision=precision)) for _ in range(M)]
    mixer = ConsensusMixer([a.net for a in agents], make_topology("star", M))
    loop = CSARLoop(agents, envs=envs, names=["sim0", "sim1", "sim2", "real"], mixer=mixer,
                    order="cta")
    bd = Breakdown()
    for a in agents:
        bd.wrap(a, "act", "act")
        bd.wrap(a, "backward", "backward")
        bd.wrap(a, "optimizer_step", "step")
    bd.wrap(mixer, "mix", "mix")
    bd.wrap(loop, "_execute", "env")
    loop.reset(seed=0)
    return loop, bd


def bench_iteration(size_name: str, reps: int, warmup: int) -> dict:
    loops = {p: make_loop(size_name, p) for p in PRECISIONS}
    for _ in range(warmup):  # lazy storage, oneDNN primitive caches
        for loop, _ in loops.values():
            loop.step()
    rows: dict[str, dict[str, list[float]]] = {p: defaultdict(list) for p in PRECISIONS}
    for r in range(reps):
        for p, (loop, bd) in loops.items():
            bd.t.clear()
            t0 = time.perf_counter()
            loop.step()
            total = time.perf_counter() - t0
            rows[p]["total"].append(total)
            for k, v in bd.t.items():
                rows[p][k].append(v)
            rows[p]["other"].append(total - sum(bd.t.values()))
            print(f"  {size_name} rep {r} {p}: {total:.2f} s "
                  + " ".join(f"{k} {v:.2f}" for k, v in bd.t.items()), flush=True)
    for loop, _ in loops.values():
        loop.close()
    out = {p: {k: stats(v) for k, v in rows[p].items()} for p in PRECISIONS}
    ratios = [a / b for a, b in zip(rows["fp32"]["total"], rows["bf16"]["total"], strict=True)]
    out["speedup_bf16_over_fp32"] = {"median": statistics.median(ratios), "per_rep": ratios}
    return out




def make_agent(size_name: str, precision: str) -> PixelDQNAgent:
    net_kw, size, _ = SIZES[size_name]
    torch.manual_seed(0)
    agent = PixelDQNAgent(SuctionNet(**net_kw, heightmap_size=size),
                          action_spec=Categorical(size * size),
                          config=AgentConfig(batch_size=4, replay_capacity=64, precision=precision))
    for _ in range(4):
        agent.add(transition(size))
    return agent


def agent_step(agent: PixelDQNAgent, size: int) -> None:
    """act + add + train_step (newest + 4 replayed), as in the issue's target."""
    td = agent.act(transition(size).exclude("next", "action"))
    td["next"] = transition(size)["next"]
    agent.add(td)
    agent.train_step()


def bench_agent_step(size_name: str, reps: int, profile_dir: Path | None = None) -> dict:
    size = SIZES[size_name][1]
    agents = {p: make_agent(size_name, p) for p in PRECISIONS}
    for a in agents.values():
        agent_step(a, size)
    times: dict[str, list[float]] = {p: [] for p in PRECISIONS}
    for _ in range(reps):
        for p, a in agents.items():
            t0 = time.perf_counter()
            agent_step(a, size)
            times[p].append(time.perf_counter() - t0)
    out = {p: stats(times[p]) for p in PRECISIONS}
    ratios = [a / b for a, b in zip(times["fp32"], times["bf16"], strict=True)]
    out["speedup_bf16_over_fp32"] = {"median": statistics.median(ratios), "per_rep": ratios}
    print(f"  {size_name} agent step: fp32 {out['fp32']['median_s']:.2f} s, bf16 "
          f"{out['bf16']['median_s']:.2f} s", flush=True)
    if profile_dir is not None:
        for p, a in agents.items():
            profile_agent_step(a, size, p, profile_dir / f"bench_iteration_profile_{p}.txt")
    return out


def bench_batched_act(size_name: str, reps: int) -> dict:
    """M acting forwards: Python loop over the agents vs one vmap over stacked parameters."""
    net_kw, size, _ = SIZES[size_name]
    torch.manual_seed(0)
    copies = [InferenceCopy(SuctionNet(**net_kw, heightmap_size=size)) for _ in range(M)]
    obs = [transition(size) for _ in range(M)]
    colors = torch.stack([o["color_heightmap"] for o in obs])[:, None]
    depths = torch.stack([o["depth_heightmap"] for o in obs])[:, None]
    params = TensorDict.from_modules(*[c.net for c in copies], as_module=True)
    base = copy.deepcopy(copies[0].net)
    base.channels_last = False  # vmap's batched tensors cannot take a channels_last layout

    def loop():
        return [c(colors[i], depths[i]) for i, c in enumerate(copies)]

    def vmapped():
        def one(p, c, d):
            with p.to_module(base):
                return base(c, d)
        return torch.vmap(one, (0, 0, 0))(params, colors, depths)

    with torch.inference_mode():
        ref = torch.stack(loop())
        torch.testing.assert_close(vmapped(), ref, atol=1e-4, rtol=1e-4)
        times: dict[str, list[float]] = {"loop": [], "vmap": []}
        for _ in range(reps):
            for name, fn in (("loop", loop), ("vmap", vmapped)):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    out = {k: stats(v) for k, v in times.items()}
    out["faster"] = min(out, key=lambda k: out[k]["median_s"])
    print(f"  {size_name} act x{M}: loop {out['loop']['median_s']:.3f} s, vmap "
          f"{out['vmap']['median_s']:.3f} s", flush=True)
    return out


def profile_agent_step(agent: PixelDQNAgent, size: int, precision: str, path: Path) -> None:
    """A torch.profiler table of one (warm) agent step, sorted by self CPU time."""
    from torch.profiler import ProfilerActivity, profile, record_function

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        td = agent.act(transition(size).exclude("next", "action"))
        td["next"] = transition(size)["next"]
        agent.add(td)
        with record_function("## train_step (backward + optimizer_step)"):
            agent.train_step()
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30)
    path.write_text(f"torch.profiler, one {size}x{size} agent step (act + add + train_step on "
                    f"newest + 4 replayed), precision={precision}, {torch.get_num_threads()} "
                    f"thread(s), sorted by self CPU time\n\n{table}\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--paper-iteration-reps", type=int, default=3,
                        help="repetitions of the (slow) paper-size 4-agent iteration")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--sizes", nargs="+", default=["paper", "default"], choices=list(SIZES))
    parser.add_argument("--no-profile", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS / "bench_iteration.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    t0 = time.time()
    results = {}
    for name in args.sizes:
        print(f"{name}:", flush=True)
        paper = name == "paper"
        profile_dir = args.out.parent if paper and not args.no_profile else None
        # the paper-size agent steps just before warm the same oneDNN primitives: no extra
        # warm-up iteration there (each costs minutes on a shared 2-core CPU)
        results[name] = {
            "agent_step": bench_agent_step(name, args.reps, profile_dir),
            "act_batched_vs_loop": bench_batched_act(name, args.reps),
            "iteration": bench_iteration(name, args.paper_iteration_reps if paper else args.reps,
                                         warmup=0 if paper else 1)}
    native, reason = bf16_support("cpu")
    result = {
        "benchmark": "bench_iteration",
        "machine": {**machine_info(), "bf16_native": native, "bf16_check": reason},
        "command": f"python benchmarks/bench_iteration.py --reps {args.reps} "
                   f"--paper-iteration-reps {args.paper_iteration_reps} --threads "
                   f"{args.threads} --sizes {' '.join(args.sizes)}",
        "setup": {name: {"net": SIZES[name][0], "heightmap": SIZES[name][1],
                         "replayed_per_step": SIZES[name][2], "agents": M}
                  for name in args.sizes},
        "note": "shared CPU: other jobs ran at the same time; fp32 and bf16 were timed "
                "interleaved, so their ratio is fairer than either absolute figure",
        "load_average_1_5_15min": {"before": load_before, "after": os.getloadavg()},
        "results": results,
        "wall_s": time.time() - t0,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""GPU speed of the pixel DQN agents, fp32 vs bf16 (AMP), paper size and default size.

One command on a CUDA machine:

    python benchmarks/bench_gpu.py            # needs torch.cuda.is_available()

prints, for the paper net (2x ResNet-18, 224x224 heightmaps zoomed to 448) and the default lite
net (64x64), fp32 and bf16 side by side (timed interleaved, CUDA-synchronised, medians):

- one agent step: ``act`` + ``add`` + ``train_step`` on the newest + ``--replayed`` transitions;
- one 4-agent compute iteration: 4 acts, 4 backward passes, one consensus mix (star, CTA),
  4 optimizer steps (the envs, CPU-bound PyBullet, are left out: ``bench_iteration.py`` times
  them);
- peak GPU memory.

The agents run with ``device="cuda"``: replay storage on the GPU, ``torch.autocast("cuda",
torch.bfloat16)`` for training, a bf16 inference copy for acting, metrics returned as 0-d
tensors (no host sync in ``backward``). TorchRL's prioritized sampler keeps its sum tree on the
CPU, so the priority update copies the batch's TD errors to the host once per step; pass
``--no-prioritized`` to time without it.

Without CUDA the script stops with exit status 2 and says so. ``--device cpu`` runs the same
code path on the CPU (a smoke check of the device-agnostic path, not a GPU figure; add
``--threads 1`` on a shared CPU).
Writes benchmarks/results/bench_gpu.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from bench_common import transition
from tensordict import TensorDict
from torchrl.data import Categorical

from csar_torchrl.consensus import ConsensusMixer
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.modules import SuctionNet, bf16_support
from csar_torchrl.training import AgentConfig, PixelDQNAgent
from csar_torchrl.training.topology import make_topology

RESULTS = Path(__file__).resolve().parent / "results"
PRECISIONS = ("fp32", "bf16")
SIZES = {"paper": (dict(variant="paper"), 224), "default": (dict(variant="lite"), 64)}
M = 4




def make_agents(size_name: str, precision: str, n: int, device: str, replayed: int,
                prioritized: bool) -> list[PixelDQNAgent]:
    net_kw, size = SIZES[size_name]
    torch.manual_seed(0)
    agents = [PixelDQNAgent(SuctionNet(**net_kw, heightmap_size=size),
                            action_spec=Categorical(size * size), config=AgentConfig(
                                batch_size=replayed, replay_capacity=256,
                                prioritized=prioritized, precision=precision, device=device))
              for _ in range(n)]
    for a in agents:
        for _ in range(replayed + 1):
            a.add(transition(size))
    return agents


def agent_step(agent: PixelDQNAgent, obs: TensorDict, nxt: TensorDict) -> None:
    td = agent.act(obs.clone())
    td["next"] = nxt
    agent.add(td)
    agent.train_step()


def iteration(agents, mixer, obs, nxt) -> None:
    """The compute of one CSAR iteration (CTA): act, add, backward, mix, optimizer step."""
    tds = [a.act(obs.clone()) for a in agents]
    for a, td in zip(agents, tds, strict=True):
        td["next"] = nxt
        a.add(td)
    for a in agents:
        a.backward()
    mixer.mix()
    for a in agents:
        a.optimizer_step()


def sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def timed_side_by_side(fns: dict, reps: int, device: str) -> dict:
    for fn in fns.values():  # warm-up (cuDNN autotuning, lazy storage)
        fn()
        fn()
    sync(device)
    times = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            sync(device)
            t0 = time.perf_counter()
            fn()
            sync(device)
            times[k].append(time.perf_counter() - t0)
    out = {k: {"median_s": statistics.median(v), "min_s": min(v), "max_s": max(v), "reps": reps}
           for k, v in times.items()}
    ratios = [a / b for a, b in zip(times["fp32"], times["bf16"], strict=True)]
    out["speedup_bf16_over_fp32"] = statistics.median(ratios)
    return out


def bench(size_name: str, args) -> dict:
    size = SIZES[size_name][1]
    obs = transition(size).exclude("next", "action")
    nxt = transition(size)["next"]
    row = {}
    single = {p: make_agents(size_name, p, 1, args.device, args.replayed, args.prioritized)[0]
              for p in PRECISIONS}
    row["agent_step"] = timed_side_by_side(
        {p: (lambda a=a: agent_step(a, obs, nxt)) for p, a in single.items()}, args.reps,
        args.device)
    del single
    if torch.device(args.device).type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
    groups = {}
    for p in PRECISIONS:
        agents = make_agents(size_name, p, M, args.device, args.replayed, args.prioritized)
        groups[p] = (agents, ConsensusMixer([a.net for a in agents], make_topology("star", M)))
    row["iteration_4_agents"] = timed_side_by_side(
        {p: (lambda g=g: iteration(g[0], g[1], obs, nxt)) for p, g in groups.items()},
        args.reps, args.device)
    if torch.device(args.device).type == "cuda":
        row["peak_memory_gib"] = torch.cuda.max_memory_allocated() / 2**30
    for what in ("agent_step", "iteration_4_agents"):
        r = row[what]
        print(f"{size_name:>7} {what:<19} fp32 {r['fp32']['median_s'] * 1e3:8.1f} ms   bf16 "
              f"{r['bf16']['median_s'] * 1e3:8.1f} ms   bf16 speed-up "
              f"{r['speedup_bf16_over_fp32']:.2f}x", flush=True)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--reps", type=int, default=10)
    parser.add_argument("--replayed", type=int, default=4)
    parser.add_argument("--no-prioritized", dest="prioritized", action="store_false")
    parser.add_argument("--sizes", nargs="+", default=["paper", "default"], choices=list(SIZES))
    parser.add_argument("--threads", type=int, default=0,
                        help="torch CPU threads (0: torch's default; 1 on a shared CPU)")
    parser.add_argument("--out", type=Path, default=RESULTS / "bench_gpu.json")
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if torch.device(args.device).type == "cuda" and not torch.cuda.is_available():
        print("bench_gpu.py: no CUDA device here (torch.cuda.is_available() is False); run it on "
              "a GPU machine, or pass --device cpu for a smoke check of the same code path.",
              file=sys.stderr)
        return 2
    if torch.device(args.device).type == "cuda":
        torch.backends.cudnn.benchmark = True
    native, reason = bf16_support(args.device)
    print(f"device {args.device}: {reason}", flush=True)
    results = {name: bench(name, args) for name in args.sizes}
    out = {"benchmark": "bench_gpu", "machine": {
        **machine_info(), "device": args.device, "bf16_native": native, "bf16_check": reason,
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None},
        "command": "python benchmarks/bench_gpu.py " + " ".join(sys.argv[1:]),
        "replayed_per_step": args.replayed, "prioritized": args.prioritized, "results": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

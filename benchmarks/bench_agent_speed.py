"""Speed of one PixelDQNAgent: training step and forward-only action selection.

Measures, for the paper-size net (2x ResNet-18, 224x224 heightmaps zoomed to 448) and the lite
net (32x32 and 64x64 heightmaps), the median wall time of

- ``agent.train_step()``: newest transition + ``batch_size`` replayed, Huber TD loss, backward,
  SGD step, priority update, target update;
- ``agent.act(td, explore=False)``: greedy forward pass on one heightmap pair.

    python benchmarks/bench_agent_speed.py [--reps 3] [--threads 1] [--precision fp32]

(``benchmarks/bench_iteration.py`` times fp32 against bf16 side by side.)

Writes benchmarks/results/bench_agent_speed.json with the machine description. Timings on a
shared CPU vary run to run; the json records the spread (min / median / max).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch
from bench_common import transition
from torchrl.data import Categorical

from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import AgentConfig, PixelDQNAgent

OUT = Path(__file__).resolve().parent / "results" / "bench_agent_speed.json"




def timed(fn, reps: int) -> dict:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
            "reps": reps}


def bench(name: str, net: SuctionNet, size: int, batch_size: int, reps: int, device,
          precision: str = "fp32") -> dict:
    agent = PixelDQNAgent(net, action_spec=Categorical(size * size), config=AgentConfig(
        batch_size=batch_size, replay_capacity=64, device=device, precision=precision))
    for _ in range(4):
        agent.add(transition(size))
    obs = transition(size).exclude("next", "action")
    row = {
        "net": name,
        "precision": agent.precision,
        "heightmap": size,
        "net_input": int(size * net.zoom),
        "params": sum(p.numel() for p in net.parameters()),
        "train_batch": 1 + batch_size,
        "train_step": timed(agent.train_step, reps),
        "act_greedy": timed(lambda: agent.act(obs.clone(), explore=False), reps),
    }
    print(f"{name:>6} {size:>3}px (input {row['net_input']}), batch {1 + batch_size}: "
          f"train_step {row['train_step']['median_s'] * 1e3:.1f} ms, "
          f"act {row['act_greedy']['median_s'] * 1e3:.1f} ms", flush=True)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"])
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    load_before = os.getloadavg()
    rows = [
        bench("paper", SuctionNet("paper", heightmap_size=224), 224, 0, args.reps, args.device,
              args.precision),
        bench("paper", SuctionNet("paper", heightmap_size=224), 224, 3, args.reps, args.device,
              args.precision),
        bench("lite", SuctionNet("lite", heightmap_size=64, lite_stride=4), 64, 8, args.reps,
              args.device, args.precision),
        bench("lite", SuctionNet("lite", heightmap_size=32, lite_stride=2), 32, 8, args.reps,
              args.device, args.precision),
    ]
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    result = {"benchmark": "bench_agent_speed", "machine": {**machine_info(), "cuda": gpu},
              "device": args.device,
              "note": "shared CPU: other jobs ran at the same time (see load_average and the "
                      "min/max spread); timings are upper bounds for an idle machine",
              "load_average_1_5_15min": {"before": load_before, "after": os.getloadavg()},
              "results": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

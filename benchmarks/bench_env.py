"""Picks per second of SimUR5Env: faithful vs fast mode.

(a) faithful: physics motion (joint position control, counted in physics steps) + 640x480
    pinhole RGB-D render (TinyRenderer) + projection into the 224x224 heightmaps;
(b) fast: kinematic motion + orthographic heightmap rendered directly at 224x224.

Each pick is one full ``env.step`` (primitive + new observation); resets at episode ends are
included. Two action streams: ``object`` (pixel at an object's centre: the full primitive with
seal, lift, drop, home) and ``random`` (uniform pixels, mostly table: approach, descend, fail).

Usage: ``python benchmarks/bench_env.py [--picks N]``; writes benchmarks/results/bench_env.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import pybullet
import torch

from csar_torchrl.envs import SimUR5Env

MODES = {
    "faithful": dict(camera="pinhole", motion="physics"),
    "fast": dict(camera="orthographic", motion="kinematic"),
}


def machine() -> dict:
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "pybullet_api": pybullet.getAPIVersion(),
        "numpy": np.__version__,
        "load_average_at_start": os.getloadavg(),
    }


def bench(mode: str, stream: str, picks: int, seed: int = 0) -> dict:
    env = SimUR5Env(**MODES[mode], seed=seed)
    rng = np.random.default_rng(seed)
    h, w = env.workspace.shape
    env.set_seed(seed)
    td = env.reset()
    successes = 0
    physics_steps = 0
    start = time.perf_counter()
    for _ in range(picks):
        if stream == "object":
            x, y, _ = env.object_positions()[0]
            i, j = env.workspace.world_to_pixel(x, y)
            action = int(i) * w + int(j)
        else:
            action = int(rng.integers(h * w))
        td["action"] = torch.tensor(action)
        out = env.step(td)["next"]
        successes += int(out["suction_success"].item())
        physics_steps += int(env.last_outcome.info.get("physics_steps", 0))
        td = env.reset() if out["done"].item() else out
    elapsed = time.perf_counter() - start
    # The observation alone, for the split between rendering and motion.
    t0 = time.perf_counter()
    for _ in range(5):
        env.backend.observe()
    observe_s = (time.perf_counter() - t0) / 5
    env.close()
    return {
        "mode": mode,
        "stream": stream,
        "picks": picks,
        "seconds": round(elapsed, 3),
        "picks_per_s": round(picks / elapsed, 2),
        "success_rate": round(successes / picks, 3),
        "observe_s": round(observe_s, 4),
        "physics_steps_per_pick": round(physics_steps / picks, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--picks", type=int, default=30)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_env.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)  # one core, as the targets say
    results = []
    for mode in MODES:
        for stream in ("object", "random"):
            r = bench(mode, stream, args.picks)
            results.append(r)
            print(f"{mode:8s} {stream:6s} {r['picks_per_s']:7.2f} picks/s  "
                  f"success {r['success_rate']:.2f}  observe {1000 * r['observe_s']:.1f} ms")
    info = machine()
    info["load_average_at_end"] = os.getloadavg()
    info["note"] = ("shared machine: a load average above the core count means other jobs ran "
                    "during the measurement and the figures are pessimistic")
    payload = {
        "benchmark": "bench_env",
        "config": "SimUR5Env paper set-up: 224x224 at 0.002 m/px, 10 cubes of 5 cm",
        "targets_picks_per_s": {"fast": 25.0, "faithful": 2.5},
        "machine": info,
        "results": results,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

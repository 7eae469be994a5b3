"""Learning evidence for sim-only pre-training: windowed success vs the random policy.

Runs the default CPU configuration of ``recipes/pretrain_sim.py`` (``recipes/config/
pretrain_sim/config.yaml``: SimUR5Env 32x32 at 0.014 m/px, kinematic motion, orthographic
heightmaps, 10 cubes of 5 cm; lite SuctionNet; PixelDQNAgent with SGD) for several seeds, a
fixed number of training steps each (no early stop), and measures in the same run the success
rate of the uniformly random policy on the same env and seeds.

    python benchmarks/bench_learning.py [--seeds 3] [--steps 300] [--window 50] [key=value ...]

Trailing ``key=value`` items override the config like hydra overrides (``agent.lr=1e-3``).
Writes benchmarks/results/bench_learning.json (per-seed curves, mean, min/max and std over
seeds, steps to reach the target) and bench_learning.png.
"""

from __future__ import annotations

import argparse
import collections
import json
import random
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import step_mdp

from csar_torchrl.envs import SimUR5Env
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import AgentConfig, PixelDQNAgent

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "config" / "pretrain_sim" / "config.yaml"
RESULTS = Path(__file__).resolve().parent / "results"


def load_config(overrides: list[str]):
    cfg = OmegaConf.load(CONFIG)
    for key in ("defaults", "hydra"):
        cfg.pop(key, None)
    cfg.merge_with_dotlist(overrides)
    return cfg


def seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def random_policy_rate(cfg, seed: int, steps: int) -> float:
    """Success rate of uniformly random pixels on the same env (same seed)."""
    seed_all(seed)
    env = SimUR5Env(**cfg.env, seed=seed)
    td, wins = env.reset(), 0
    for _ in range(steps):
        td = env.rand_step(td)
        wins += bool(td["next", "suction_success"])
        td = step_mdp(td)
        if bool(td["done"]):
            td = env.reset()
    env.close()
    return wins / steps


def train(cfg, seed: int, steps: int) -> list[bool]:
    """The recipe's loop for a fixed number of steps; returns per-step suction success."""
    seed_all(seed)
    env = SimUR5Env(**cfg.env, seed=seed)
    net = SuctionNet(**cfg.net, heightmap_size=cfg.env.heightmap_size)
    agent = PixelDQNAgent(net, action_spec=env.action_spec, config=AgentConfig(**cfg.agent))
    td, successes = env.reset(), []
    for _ in range(steps):
        td = env.step(agent.act(td))
        agent.add(td)
        agent.train_step()
        successes.append(bool(td["next", "suction_success"]))
        td = step_mdp(td)
        if bool(td["done"]):
            td = env.reset()
    env.close()
    return successes


def windowed(successes: list[bool], window: int) -> list[float]:
    """Success rate over the last ``window`` picks (fewer at the start)."""
    out, buf = [], collections.deque(maxlen=window)
    for s in successes:
        buf.append(s)
        out.append(sum(buf) / len(buf))
    return out


def first_step_at(curve: list[float], target: float, window: int) -> int | None:
    for i, v in enumerate(curve):
        if i + 1 >= window and v >= target:
            return i + 1
    return None


def plot(path: Path, curves: np.ndarray, seeds: list[int], random_rates: list[float],
         target: float, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.arange(1, curves.shape[1] + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, c in enumerate(curves):
        ax.plot(steps, c, lw=0.8, alpha=0.5, label=f"seed {seeds[k]}")
    ax.plot(steps, curves.mean(0), color="k", lw=2, label="mean over seeds")
    ax.fill_between(steps, curves.min(0), curves.max(0), color="k", alpha=0.1,
                    label="min-max over seeds")
    ax.axhline(float(np.mean(random_rates)), color="r", ls="--",
               label=f"random policy ({np.mean(random_rates):.3f})")
    ax.axhline(target, color="g", ls=":", label=f"target {target}")
    ax.set_xlabel("training step (one pick each)")
    ax.set_ylabel("windowed suction success")
    ax.set_ylim(0, 1)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--window", type=int, default=50)
    parser.add_argument("--random-steps", type=int, default=300)
    parser.add_argument("--target", type=float, default=0.5)
    parser.add_argument("--name", default="bench_learning")
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. agent.lr=1e-3")
    args = parser.parse_args()
    torch.set_num_threads(1)  # the lite net is fastest single-threaded; the CPU is shared
    cfg = load_config(args.overrides)

    t0 = time.time()
    random_rates, runs = [], []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        random_rates.append(random_policy_rate(cfg, 10_000 + seed, args.random_steps))
        t = time.time()
        successes = train(cfg, seed, args.steps)
        curve = windowed(successes, args.window)
        runs.append({"seed": seed, "successes": [int(s) for s in successes], "curve": curve,
                     "final_window": curve[-1],
                     "steps_to_target": first_step_at(curve, args.target, args.window),
                     "wall_s": time.time() - t})
        print(f"seed {seed}: random {random_rates[-1]:.3f}, final window {curve[-1]:.2f}, "
              f"steps to {args.target}: {runs[-1]['steps_to_target']} "
              f"({runs[-1]['wall_s']:.0f} s)", flush=True)
    curves = np.array([r["curve"] for r in runs])
    finals = curves[:, -1]
    best = curves[:, args.window - 1:].max(1)
    result = {
        "benchmark": "bench_learning",
        "machine": machine_info(),
        "command": "python benchmarks/bench_learning.py " + " ".join(
            [f"--seeds {args.seeds}", f"--first-seed {args.first_seed}",
             f"--steps {args.steps}", f"--window {args.window}", *args.overrides]),
        "config": OmegaConf.to_container(cfg, resolve=True),
        "seeds": [r["seed"] for r in runs], "steps": args.steps, "window": args.window,
        "target": args.target,
        "random_policy": {"rates": random_rates, "mean": float(np.mean(random_rates)),
                          "std": float(np.std(random_rates)), "steps_per_seed": args.random_steps},
        "final_window": {"mean": float(finals.mean()), "std": float(finals.std()),
                         "min": float(finals.min()), "max": float(finals.max())},
        "best_window": {"mean": float(best.mean()), "min": float(best.min()),
                        "max": float(best.max())},
        "steps_to_target": [r["steps_to_target"] for r in runs],
        "seeds_reaching_target": sum(r["steps_to_target"] is not None for r in runs),
        "mean_curve": curves.mean(0).tolist(),
        "std_curve": curves.std(0).tolist(),
        "runs": runs,
        "wall_s": time.time() - t0,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(result, indent=1))
    title = (f"{args.seeds} seeds, {cfg.env.heightmap_size}px {cfg.net.variant} net, "
             f"{cfg.agent.optimizer} lr {cfg.agent.lr}, window {args.window}")
    plot(RESULTS / f"{args.name}.png", curves, [r["seed"] for r in runs], random_rates,
         args.target, title)
    print(json.dumps({k: result[k] for k in ("random_policy", "final_window", "best_window",
                                             "steps_to_target")}, indent=1))


if __name__ == "__main__":
    main()

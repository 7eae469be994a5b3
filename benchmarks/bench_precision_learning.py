"""Learning equivalence of bf16 and fp32 compute: same config and seeds, curves, frozen success.

Runs the setup of ``benchmarks/bench_learning.py`` (the default CPU config of
``recipes/pretrain_sim.py``: SimUR5Env 32x32, lite SuctionNet, PixelDQNAgent with SGD, one pick and
one training step per step) once with ``agent.precision=fp32`` and once with
``agent.precision=bf16`` for each seed, then evaluates each final agent frozen (greedy, no
exploration, no learning) on the same held-out scenes
(:func:`csar_torchrl.training.evaluate.evaluate_policy`).

    nice -n 10 python benchmarks/bench_precision_learning.py [--seeds 3] [--steps 300] \
        [--eval-picks 100] [key=value ...]

"Within noise": the difference of the means over seeds is at most twice its standard error
(seed-to-seed spread of both precisions, never below the binomial error of the evaluation picks).
Writes benchmarks/results/bench_precision_learning.json and .png.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from csar_torchrl.envs import SimUR5Env
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.training import PixelDQNAgent
from csar_torchrl.training.evaluate import evaluate_policy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_learning  # noqa: E402  (the same setup, loop and curve helpers)

RESULTS = Path(__file__).resolve().parent / "results"
PRECISIONS = ("fp32", "bf16")


class _Recorded(PixelDQNAgent):
    """bench_learning's agent, remembered so that it can be evaluated frozen afterwards."""

    last: PixelDQNAgent | None = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _Recorded.last = self


def run(cfg, seed: int, steps: int, eval_picks: int) -> dict:
    bench_learning.PixelDQNAgent = _Recorded
    t = time.time()
    successes = bench_learning.train(cfg, seed, steps)  # bench_learning's loop, unchanged
    wall = time.time() - t
    agent = _Recorded.last
    env = SimUR5Env(**cfg.env, seed=20_000 + seed)
    res = evaluate_policy(agent, env, num_scenes=-(-eval_picks // 5), picks_per_scene=5,
                          seed_stream=seed)
    frozen = [r.success for r in res.records[:eval_picks]]
    env.close()
    return {"seed": seed, "precision": agent.precision, "successes": [int(s) for s in successes],
            "frozen_success": float(np.mean(frozen)), "frozen_picks": len(frozen),
            "train_wall_s": wall}


def within_noise(a: list[float], b: list[float], picks: int) -> dict:
    a, b = np.asarray(a), np.asarray(b)
    se = math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)) if len(a) > 1 else 0.0
    p = float(np.clip((a.mean() + b.mean()) / 2, 0.05, 0.95))
    se = max(se, math.sqrt(2 * p * (1 - p) / (picks * len(a))))
    diff = float(b.mean() - a.mean())
    return {"fp32_mean": float(a.mean()), "bf16_mean": float(b.mean()), "diff_bf16_minus_fp32":
            diff, "standard_error": se, "within_2se": bool(abs(diff) <= 2 * se)}


def plot(path: Path, curves: dict, frozen: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [3, 1]})
    for prec, color in zip(PRECISIONS, ("tab:blue", "tab:orange"), strict=True):
        c = np.array(curves[prec])
        steps = np.arange(1, c.shape[1] + 1)
        for row in c:
            ax.plot(steps, row, color=color, lw=0.6, alpha=0.35)
        ax.plot(steps, c.mean(0), color=color, lw=2, label=f"{prec} (mean of {len(c)} seeds)")
        bx.scatter([prec] * len(frozen[prec]), frozen[prec], color=color)
        bx.errorbar([prec], [np.mean(frozen[prec])], yerr=[np.std(frozen[prec])], color="k",
                    capsize=6, fmt="_")
    ax.set_xlabel("training step (one pick each)")
    ax.set_ylabel("windowed online success")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=9)
    bx.set_ylim(0, 1)
    bx.set_title("final frozen greedy success", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--window", type=int, default=50)
    parser.add_argument("--eval-picks", type=int, default=100)
    parser.add_argument("--name", default="bench_precision_learning")
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. agent.lr=1e-3")
    args = parser.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    runs = []
    for seed in range(args.seeds):
        for prec in PRECISIONS:  # interleaved: both precisions see the same machine load
            cfg = bench_learning.load_config([*args.overrides, f"agent.precision={prec}"])
            r = run(cfg, seed, args.steps, args.eval_picks)
            r["curve"] = bench_learning.windowed(r["successes"], args.window)
            runs.append(r)
            print(f"seed {seed} {prec}: final window {r['curve'][-1]:.2f}, frozen greedy "
                  f"{r['frozen_success']:.2f} ({r['train_wall_s']:.0f} s)", flush=True)
    by = {p: [r for r in runs if r["precision"] == p] for p in PRECISIONS}
    curves = {p: [r["curve"] for r in by[p]] for p in PRECISIONS}
    frozen = {p: [r["frozen_success"] for r in by[p]] for p in PRECISIONS}
    final = {p: [c[-1] for c in curves[p]] for p in PRECISIONS}
    result = {
        "benchmark": "bench_precision_learning",
        "machine": machine_info(),
        "command": "nice -n 10 python benchmarks/bench_precision_learning.py " + " ".join(
            [f"--seeds {args.seeds}", f"--steps {args.steps}", f"--window {args.window}",
             f"--eval-picks {args.eval_picks}", *args.overrides]),
        "config": bench_learning.OmegaConf.to_container(
            bench_learning.load_config(args.overrides), resolve=True),
        "frozen_greedy_success": within_noise(frozen["fp32"], frozen["bf16"], args.eval_picks),
        "final_window_success": within_noise(final["fp32"], final["bf16"], args.window),
        "mean_curve": {p: np.mean(curves[p], 0).tolist() for p in PRECISIONS},
        "train_wall_s": {p: [r["train_wall_s"] for r in by[p]] for p in PRECISIONS},
        "runs": runs,
        "wall_s": time.time() - t0,
    }
    result["equivalent"] = bool(result["frozen_greedy_success"]["within_2se"]
                                and result["final_window_success"]["within_2se"])
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(result, indent=1))
    cfg = bench_learning.load_config(args.overrides)
    plot(RESULTS / f"{args.name}.png", curves, frozen,
         f"bf16 vs fp32, {args.seeds} seeds, {cfg.env.heightmap_size}px {cfg.net.variant} net, "
         f"window {args.window}")
    print(json.dumps({k: result[k] for k in ("frozen_greedy_success", "final_window_success",
                                             "equivalent")}, indent=1))


if __name__ == "__main__":
    main()

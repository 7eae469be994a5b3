"""The paper's three CSAR experiments on the simulated-hardware real robot, >= 3 seeds each.

    python benchmarks/run_paper_experiments.py                  # all three, seeds 0 1 2
    python benchmarks/run_paper_experiments.py --only num_sim --seeds 0 1 2 3
    python benchmarks/run_paper_experiments.py --preset smoke --out /tmp/x --runs /tmp/x/runs
    python benchmarks/run_paper_experiments.py --table   # Markdown tables of the results

1. sim-and-real (CSAR, 3 sim + 1 real) vs sim-to-real (real alone), both from the model
   pre-trained to 0.5 (paper Fig. 4), plus the shared-replay baseline (one agent);
2. 1 / 2 / 3 sim agents + 1 real (paper Fig. 5: ~260 / 240 / 140 steps to 80 %);
3. pre-training to 0.3 / 0.5 / 0.7 / 0.9 before CSAR with 3 sim (paper Fig. 6: 0.5 best).

Runs shared between experiments (3 sim + 1 real at 0.5) are run once (``--runs``); one sim-only
pre-training is cached and reused by all. Every study can be interrupted and restarted: finished
runs are skipped, interrupted ones resumed. Writes benchmarks/results/csar_{sim_to_real,num_sim,
pretrain}.{json,csv,png} and prints the tables. Beyond the paper: ``--only num_sim_more`` (1, 2,
3, 5, 7 sim) and ``--only topology`` (star / complete / ring / line x CTA / ATC).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from csar_torchrl.experiments.studies import format_study, run_study

REPO = Path(__file__).resolve().parents[1]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"


def _variant(strategy="sim_and_real", num_sim=3, level=0.5):
    return [f"strategy={strategy}", f"num_sim={num_sim}", f"pretrain.level={level}"]


EXPERIMENTS = {
    "sim_to_real": ("csar_sim_to_real", "Sim-and-real (CSAR) vs sim-to-real", {
        "sim-and-real (3 sim + 1 real)": _variant(),
        "sim-to-real (real alone)": _variant("sim_to_real"),
        "shared replay (1 agent, 3 sim + real)": _variant("shared_replay"),
    }),
    "num_sim": ("csar_num_sim", "CSAR: number of sim agents", {
        f"{n} sim + 1 real": _variant(num_sim=n) for n in (1, 2, 3)
    }),
    "pretrain": ("csar_pretrain", "CSAR (3 sim + 1 real): sim pre-training level", {
        f"pre-trained to {lv}": _variant(level=lv) for lv in (0.3, 0.5, 0.7, 0.9)
    }),
    # beyond the paper (not run by default)
    "num_sim_more": ("csar_num_sim_more", "CSAR: more sim agents", {
        f"{n} sim + 1 real": _variant(num_sim=n) for n in (1, 2, 3, 5, 7)
    }),
    "topology": ("csar_topology", "CSAR (3 sim + 1 real): topology and order", {
        f"{t} {o.upper()}": [*_variant(), *([] if (t, o) == ("star", "cta") else [  # = default
            f"consensus.topology={t}", f"consensus.order={o}"])]
        for t in ("star", "complete", "ring", "line") for o in ("cta", "atc")
    }),
}
PAPER = ["sim_to_real", "num_sim", "pretrain"]
# the paper's figures (Liu et al., ICRA 2023, Figs. 4-6), read off the plots
PAPER_FIGURES = {
    "sim-and-real (3 sim + 1 real)": "~140 steps to 80 %; ahead of sim-to-real",
    "sim-to-real (real alone)": "slower than sim-and-real",
    "shared replay (1 agent, 3 sim + real)": "(not in the paper)",
    "1 sim + 1 real": "~260", "2 sim + 1 real": "~240", "3 sim + 1 real": "~140",
    "pre-trained to 0.3": "slower than 0.5", "pre-trained to 0.5": "best",
    "pre-trained to 0.7": "slower than 0.5", "pre-trained to 0.9": "slower than 0.5",
}


def results_table(out_dir: Path, keys) -> str:
    """Markdown tables of finished studies, with the paper's figure next to each variant."""
    import json

    parts = []
    for key in keys:
        name, title, _ = EXPERIMENTS[key]
        path = Path(out_dir) / f"{name}.json"
        if not path.is_file():
            continue
        res = json.loads(path.read_text())
        lines = [f"**{title}** ({len(res['seeds'])} seeds; `{path.name}`, `{name}.png`)", "",
                 "| variant | paper | seeds reaching 80 % | steps to 80 % (mean +- std over "
                 "seeds reaching it) | per seed | final success | mean success over 270 steps |",
                 "|---|---|---|---|---|---|---|"]
        labels = [v for v in EXPERIMENTS[key][2] if v in res["aggregate"]]
        for label in labels:
            a = res["aggregate"][label]
            st, fs, ms = a["steps_to_threshold_reached"], a["final_success"], a["mean_success"]
            steps = "-" if st["mean"] is None else f"{st['mean']:.0f} +- {st['std']:.0f}"
            per = ", ".join("-" if v is None else str(v) for v in a["steps_to_threshold"])
            lines.append(f"| {label} | {PAPER_FIGURES.get(label, '-')} | {a['reached']} | {steps} "
                         f"| {per} | {fs['mean']:.2f} +- {fs['std']:.2f} | "
                         f"{ms['mean']:.2f} +- {ms['std']:.2f} |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--only", nargs="*", choices=list(EXPERIMENTS), default=PAPER,
                   help="experiments to run (default: the paper's three)")
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    p.add_argument("--preset", default="default", help="csar preset (default | smoke)")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--runs", default=str(REPO / "runs" / "paper"), help="run folders")
    p.add_argument("--set", nargs="*", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="csar config overrides, e.g. --set total_steps=200 agent.lr=5e-4")
    p.add_argument("--table", action="store_true",
                   help="only print the Markdown tables of finished results (README results)")
    args = p.parse_args(argv)
    if args.table:
        print(results_table(Path(args.out), args.only))
        return 0
    torch.set_num_threads(1)
    for key in args.only:
        name, title, variants = EXPERIMENTS[key]
        overrides = [f"pretrain.cache_dir={Path(args.runs) / 'pretrained'}", "progress=false",
                     *args.overrides]
        results = run_study(name, variants, config_dir=CSAR_CONFIG, seeds=args.seeds,
                            out_dir=args.out, preset=args.preset, overrides=overrides,
                            title=title, runs_dir=args.runs)
        print(f"\n== {title} ({len(args.seeds)} seeds) -> {Path(args.out) / name}.json")
        print(format_study(results), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

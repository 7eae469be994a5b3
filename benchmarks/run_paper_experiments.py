"""The paper's three CSAR experiments on the simulated-hardware real robot, >= 3 seeds each.

    python benchmarks/run_paper_experiments.py                  # all three, seeds 0 1 2
    python benchmarks/run_paper_experiments.py --only num_sim --seeds 0 1 2 3
    python benchmarks/run_paper_experiments.py --preset smoke --out /tmp/x --runs /tmp/x/runs
    python benchmarks/run_paper_experiments.py --table   # Markdown tables of the results

1. sim-and-real (CSAR, 3 sim + 1 real) vs sim-to-real (real alone), both from the model
   pre-trained to 0.5 (paper Fig. 4), plus the shared-replay baseline (one agent);
2. 1 / 2 / 3 sim agents + 1 real (paper Fig. 5: ~260 / 240 / 140 steps to 80 %);
3. pre-training to 0.3 / 0.5 / 0.7 / 0.9 before CSAR with 3 sim (paper Fig. 6: 0.5 best).

Every experiment is one hydra multirun of ``recipes/csar.py`` into ``<--runs>/<name>/<job>``
(the variant 3 sim + 1 real at 0.5 is run by each study that has it: run folders are no longer
shared between studies), reported by :func:`csar_torchrl.experiments.studies.study_report`; one
sim-only pre-training is cached and reused by all. Every study can be interrupted and restarted
(the same command: finished jobs are skipped, interrupted ones resumed; other ``--seeds`` need
another ``--runs``). Writes benchmarks/results/csar_{sim_to_real,num_sim,pretrain}.{json,csv,png}
and prints the tables. Beyond the paper: ``--only num_sim_more`` (1, 2,
3, 5, 7 sim) and ``--only topology`` (star / complete / ring / line x CTA / ATC).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from csar_torchrl.experiments.studies import format_study, study_report

REPO = Path(__file__).resolve().parents[1]
#: every variant is 3 sim + 1 real, CSAR, pre-trained to 0.5 unless its study sweeps the key
BASE = {"strategy": "sim_and_real", "num_sim": "3", "pretrain.level": "0.5"}

EXPERIMENTS = {  # key -> (results name, title, the sweep: config key -> values)
    "sim_to_real": ("csar_sim_to_real", "Sim-and-real (CSAR) vs sim-to-real",
                    {"strategy": ["sim_and_real", "sim_to_real", "shared_replay"]}),
    "num_sim": ("csar_num_sim", "CSAR: number of sim agents", {"num_sim": [1, 2, 3]}),
    "pretrain": ("csar_pretrain", "CSAR (3 sim + 1 real): sim pre-training level",
                 {"pretrain.level": [0.3, 0.5, 0.7, 0.9]}),
    # beyond the paper (not run by default)
    "num_sim_more": ("csar_num_sim_more", "CSAR: more sim agents", {"num_sim": [1, 2, 3, 5, 7]}),
    "topology": ("csar_topology", "CSAR (3 sim + 1 real): topology and order",
                 {"consensus.topology": ["star", "complete", "ring", "line"],
                  "consensus.order": ["cta", "atc"]}),
}
PAPER = ["sim_to_real", "num_sim", "pretrain"]
# the paper's figures (Liu et al., ICRA 2023, Figs. 4-6), read off the plots; the labels of the
# committed results (before the studies were hydra multiruns) and of the study report
PAPER_FIGURES = {
    "sim-and-real (3 sim + 1 real)": "~140 steps to 80 %; ahead of sim-to-real",
    "sim-and-real (CSAR)": "~140 steps to 80 %; ahead of sim-to-real",
    "sim-to-real (real alone)": "slower than sim-and-real",
    "shared replay (1 agent, 3 sim + real)": "(not in the paper)",
    "shared replay (1 agent)": "(not in the paper)",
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
        labels = [v for v in res.get("variant_order", res["aggregate"]) if v in res["aggregate"]]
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


def multirun_args(key: str, *, seeds, preset: str, runs: Path, overrides=()) -> list[str]:
    """The ``recipes/csar.py --multirun`` command line of one experiment."""
    name, _, sweep = EXPERIMENTS[key]
    values = {**BASE, **{k: ",".join(str(v) for v in vs) for k, vs in sweep.items()},
              "seed": ",".join(str(s) for s in seeds)}
    given = {o.split("=", 1)[0].lstrip("+") for o in overrides}
    values = {k: v for k, v in values.items() if k not in given}  # --set wins (hydra: one each)
    return [sys.executable, str(REPO / "recipes" / "csar.py"), "--multirun", f"preset={preset}",
            *(f"{k}={v}" for k, v in values.items()),
            f"pretrain.cache_dir={runs / 'pretrained'}", "progress=false", "num_threads=1",
            f"hydra.sweep.dir={runs / name}", *overrides]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--only", nargs="*", choices=list(EXPERIMENTS), default=PAPER,
                   help="experiments to run (default: the paper's three)")
    p.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    p.add_argument("--preset", default="default", help="csar preset (default | smoke)")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--runs", default=str(REPO / "runs" / "paper"),
                   help="sweep folders (<runs>/<name>/<job>) and the pre-training cache")
    p.add_argument("--set", nargs="*", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="csar config overrides, e.g. --set total_steps=200 agent.lr=5e-4")
    p.add_argument("--table", action="store_true",
                   help="only print the Markdown tables of finished results (README results)")
    args = p.parse_args(argv)
    if args.table:
        print(results_table(Path(args.out), args.only))
        return 0
    runs = Path(args.runs).resolve()
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    status = 0
    for key in args.only:
        name, title, _ = EXPERIMENTS[key]
        cmd = multirun_args(key, seeds=args.seeds, preset=args.preset, runs=runs,
                            overrides=args.overrides)
        status |= subprocess.run(cmd, cwd=REPO, env=env).returncode  # a failed job: report all
        results = study_report([runs / name], name=name, out_dir=args.out, title=title)
        print(f"\n== {title} ({len(args.seeds)} seeds) -> {Path(args.out) / name}.json")
        print(format_study(results), flush=True)
    return 1 if status else 0


if __name__ == "__main__":
    sys.exit(main())

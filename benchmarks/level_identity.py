"""Pre-training levels that are one network: check it bitwise, then pair the arms over all seeds.

    python benchmarks/level_identity.py --low 0.7 --high 0.9 --reference sim_and_real \
        --runs runs/studies/lite_paper --cache runs/pretrained

The frozen greedy level of the lite net on sim cubes jumps (e.g. 0.06 -> 1.00 within 10
pre-training steps), so for some pre-training seeds the first measurement past ``--low`` is
already past ``--high``: both level files hold the same network. This script

1. hashes the networks of ``level_<low>.pt`` and ``level_<high>.pt`` in every pre-training cache
   of ``--cache`` and lists the caches where they are equal (same step, same bytes);
2. for every seed that ran both arms, checks that the runs from identical starts are identical
   too (sha256 of every tensor of ``final.pt``, and ``frozen_eval.json`` byte for byte);
3. fills the ``--high`` arm's missing seeds whose start is bitwise the ``--low`` start with the
   ``--low`` run of that seed (a deterministic run of the same start and seed), and contrasts
   the completed arm with ``--reference`` (paired by seed: steps to 80 %, AUC, final novel).

Run folders are found under ``--runs`` by their ``config.yaml`` (``pretrain.level``,
``strategy``, ``num_sim``, ``seed``). Writes ``--out`` (JSON) and prints the contrasts.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import torch
import yaml

from csar_torchrl.experiments.paired_stats import paired_contrasts
from csar_torchrl.experiments.studies import load_runs


def tensor_digest(obj) -> str:
    """sha256 over every tensor of a (nested) state, keys in sorted order."""
    h = hashlib.sha256()

    def walk(x, path=""):
        if isinstance(x, torch.Tensor):
            h.update(path.encode())
            h.update(x.detach().cpu().contiguous().numpy().tobytes())
        elif isinstance(x, dict):
            for k in sorted(x, key=str):
                walk(x[k], f"{path}/{k}")
        elif isinstance(x, (list, tuple)):
            for i, v in enumerate(x):
                walk(v, f"{path}[{i}]")

    walk(obj)
    return h.hexdigest()


def runs_by_level(root: Path, *, strategy: str, num_sim: int) -> dict[tuple[float, int], dict]:
    """``{(pretrain.level, seed): run}`` of the finished runs in the sweep folders under ``root``
    (each run as :func:`~csar_torchrl.experiments.studies.study_report` groups it)."""
    runs = {}
    for run in load_runs(sorted(d for d in root.iterdir() if d.is_dir())):
        c = run["config"]
        if (run["summary"] is None or run["frozen"] is None or c.get("strategy") != strategy
                or int(c.get("num_sim", -1)) != num_sim):
            continue
        entry = {**run["summary"], "run_dir": run["run_dir"], "frozen": run["frozen"]}
        runs.setdefault((float(c["pretrain.level"]), int(c["seed"])), entry)
    return runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--low", type=float, default=0.7)
    p.add_argument("--high", type=float, default=0.9)
    p.add_argument("--reference", type=float, default=0.5, help="the reference arm's level")
    p.add_argument("--strategy", default="sim_and_real")
    p.add_argument("--num-sim", type=int, default=3)
    p.add_argument("--runs", type=Path, default=Path("runs/studies/lite_paper"))
    p.add_argument("--cache", type=Path, default=Path("runs/pretrained"))
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    p.add_argument("--out", type=Path,
                   default=Path("benchmarks/results/lite_paper/level_identity.json"))
    args = p.parse_args(argv)

    starts = {}
    for cache in sorted(args.cache.iterdir()):
        lo, hi = cache / f"level_{args.low:.2f}.pt", cache / f"level_{args.high:.2f}.pt"
        if not (lo.is_file() and hi.is_file()):
            continue
        a, b = (torch.load(f, weights_only=True) for f in (lo, hi))
        seed = int(yaml.safe_load((cache / "config.yaml").read_text()).get("seed", -1))
        starts[seed] = {"cache": cache.name, "same_network": tensor_digest(a["agent"]["net"])
                        == tensor_digest(b["agent"]["net"]),
                        "steps": [int(a["step"]), int(b["step"])],
                        "measured": [float(a["success_rate"]), float(b["success_rate"])]}

    runs = runs_by_level(args.runs, strategy=args.strategy, num_sim=args.num_sim)
    checked, arm, filled = [], {}, []
    for s in args.seeds:
        lo, hi = runs.get((args.low, s)), runs.get((args.high, s))
        same_start = starts.get(s % 3, {}).get("same_network", False)
        if lo is not None and hi is not None:
            folders = [Path(r["run_dir"]) for r in (lo, hi)]
            weights = [tensor_digest(torch.load(f / "final.pt", weights_only=True))
                       for f in folders]
            curves = [(f / "frozen_eval.json").read_bytes() for f in folders]
            same = weights[0] == weights[1] and curves[0] == curves[1]
            checked.append({"seed": s, "same_start": same_start, "identical_run": same})
        if hi is not None:
            arm[s] = hi
        elif lo is not None and same_start:
            arm[s] = lo
            filled.append(s)
    ref = [runs[(args.reference, s)] for s in args.seeds if (args.reference, s) in runs]
    (row,) = paired_contrasts({"reference": ref, "high": [{**r, "seed": s} for s, r in
                                                          sorted(arm.items())]},
                              reference="reference")
    contrasts = {m: row[m] for m in ("frozen_steps_to_threshold", "frozen_auc",
                                     "frozen_final_success")}
    out = {"low": args.low, "high": args.high, "reference": args.reference,
           "starts_by_pretrain_seed": starts, "run_identity_checks": checked,
           "high_arm": {str(s): r["run_dir"] for s, r in sorted(arm.items())},
           "filled_from_low": filled, "contrasts_high_minus_reference": contrasts,
           "command": "python benchmarks/level_identity.py " + " ".join(argv or sys.argv[1:])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1, default=str) + "\n")
    print(json.dumps({k: out[k] for k in ("starts_by_pretrain_seed", "run_identity_checks",
                                          "filled_from_low")}, indent=1))
    for metric, c in contrasts.items():
        print(f"{args.high} - {args.reference} {metric}: " + json.dumps(c, default=str))
    print(f"wrote {args.out}")
    return 0 if all(c["identical_run"] for c in checked if c["same_start"]) else 1


if __name__ == "__main__":
    sys.exit(main())

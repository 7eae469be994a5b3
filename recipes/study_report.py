"""The report of a study: the run folders of a hydra multirun grouped into variants over seeds.

    python recipes/study_report.py runs/studies/csar_num_sim/<timestamp> --name csar_num_sim
    python recipes/study_report.py runs/csar/multirun-<timestamp>      # any csar --multirun
    python recipes/study_report.py DIR_A DIR_B --name both --out results/   # several sweeps
    python recipes/study_report.py DIR --by num_sim --markdown          # choose the variant keys

Reads every run folder (``config.yaml``, ``metrics.json``, ``frozen_eval.json`` when the run had
``frozen_eval.every > 0``), groups them by the keys the multirun swept (``seed`` apart), and
writes ``<name>.json`` (every run + per-variant aggregates + the machine), ``<name>.csv`` (one
row per run) and ``<name>.png`` (windowed success of the main robot: mean, +-1 std, min-max
over seeds) into ``--out`` (default: the first folder), then prints the table. With frozen
evaluations the headline column is the real steps until the frozen greedy policy reaches 80 %,
per evaluated cell, beside the online windowed one, and every variant is contrasted with the
reference (``--reference``, default the first variant) over the seeds both ran: the paired
difference of frozen steps to 80 % and AUC on real cubes and of final success on real novel
shapes, with its mean, 95 % t interval and exact sign-flip p-value. Failed or unfinished runs
are listed in the JSON's ``errors`` and on stderr (exit status 1 with ``--strict``).
"""

from __future__ import annotations

import argparse
import sys

from csar_torchrl.experiments.studies import format_study, study_report


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("dirs", nargs="+", help="hydra sweep folders and/or run folders")
    p.add_argument("--name", default="study", help="file stem of the results (default: study)")
    p.add_argument("--out", default=None, help="output folder (default: the first folder)")
    p.add_argument("--title", default="", help="plot title (default: the name)")
    p.add_argument("--by", nargs="+", default=None, metavar="KEY",
                   help="config keys that make a variant (default: the swept keys)")
    p.add_argument("--reference", default=None, metavar="VARIANT",
                   help="the variant the others are contrasted with, paired by seed "
                        "(default: the first)")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.add_argument("--strict", action="store_true", help="exit 1 if a run has no metrics.json")
    args = p.parse_args(argv)
    results = study_report(args.dirs, name=args.name, out_dir=args.out, title=args.title,
                           by=args.by, reference=args.reference)
    print(format_study(results, markdown=args.markdown))
    for err in results["errors"]:
        print(f"{err['run_dir']} ({err['variant']}, seed {err['seed']}): {err['error']}",
              file=sys.stderr)
    return 1 if args.strict and results["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())

"""The safety fuzz: ``--n`` random and hostile commands through the safety layer (issue 10).

    python benchmarks/fuzz_safety.py                       # 50,000 commands, about 1-3 min
    python benchmarks/fuzz_safety.py --n 2000 --seed 0     # a quick one
    git show REV:csar_torchrl/envs/real/safety/layer.py > /tmp/old_safety.py  # or REV:.../safety.py
    python benchmarks/fuzz_safety.py --safety-file /tmp/old_safety.py --out /tmp/old.json

Every command that reaches the fake arm or gripper is judged by an oracle that shares no code
with the layer (``tests/envs/real/safety_fuzz.py``: what is unsafe, the fakes, the attack
generators). Prints the counts and writes ``benchmarks/results/fuzz_safety.json`` (with the
machine, the commit and the file of the layer under test); exit status 1 if an unsafe command
got through. Run as a script it fuzzes the checkout it is in, not an installed one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if __name__ == "__main__":  # the layer (and the oracle, under tests/) of this checkout
    sys.path.insert(0, str(REPO))
from csar_torchrl.atomic_io import atomic_write  # noqa: E402
from csar_torchrl.experiments.studies import machine_info  # noqa: E402
from tests.envs.real.safety_fuzz import load_safety, run_fuzz  # noqa: E402

RESULTS = REPO / "benchmarks" / "results" / "fuzz_safety.json"
ORACLE = "tests/envs/real/safety_fuzz.py"


def _git_commit() -> str | None:
    """HEAD, with ``+dirty`` when envs/real (the layer), the oracle or this file differ from it."""
    import csar_torchrl.envs.real as real

    layer = Path(real.__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=REPO, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", str(layer), ORACLE,
                                "benchmarks/fuzz_safety.py"], cwd=REPO, timeout=10).returncode
    except (OSError, subprocess.SubprocessError):
        return None
    return (head + ("+dirty" if dirty else "")) or None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=50_000, help="commands to send")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--safety-file", default=None,
                        help="fuzz this safety layer file (safety/layer.py, or an old safety.py) "
                             "instead of the installed one")
    parser.add_argument("--out", type=Path, default=None,
                        help="results JSON (default benchmarks/results/fuzz_safety.json; with "
                             "--safety-file nothing is written unless --out is given)")
    args = parser.parse_args(argv)
    safety = load_safety(args.safety_file)
    commit = _git_commit()  # the code under test, read before the run
    result = run_fuzz(args.n, seed=args.seed, safety=safety)
    out = {
        "benchmark": "fuzz_safety",
        "command": "python benchmarks/fuzz_safety.py " + " ".join(argv or sys.argv[1:]),
        "safety_under_test": args.safety_file or "csar_torchrl.envs.real.safety (installed)",
        "safety_module_file": getattr(safety, "__file__", None),
        "git_commit": commit,
        "machine": {**machine_info(), "numpy": np.__version__},
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seed": args.seed,
        "target": "unsafe_reached == 0",
        **result,
    }
    path = args.out if args.out is not None else (RESULTS if args.safety_file is None else None)
    if path is not None:
        text = json.dumps(out, indent=2, default=repr) + "\n"
        atomic_write(path, lambda f: f.write(text), binary=False)
        print(f"wrote {path}")
    print(json.dumps({k: out[k] for k in ("commands", "sent", "reached_hardware", "refused",
                                          "unsafe_reached", "unsafe_by_reason",
                                          "other_exceptions", "seconds")}, indent=1))
    return 0 if result["unsafe_reached"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

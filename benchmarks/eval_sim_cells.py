"""The final real agent of each lite_paper run, frozen and greedy, on the sim cells (cubes,
cylinders, novel; 10 held-out scenes x 4 picks), and the depth heuristic on the same scenes.

    python benchmarks/eval_sim_cells.py sim_and_real     # runs/studies/lite_paper/<arm>/<job>
    python benchmarks/eval_sim_cells.py sim_to_real      # also scores the heuristic

Writes benchmarks/results/lite_paper/sim_cells_<arm>.json.
"""

import json
import sys
from pathlib import Path

from omegaconf import OmegaConf

from csar_torchrl.experiments.frozen_eval import load_policy, make_eval_env
from csar_torchrl.training.evaluate import evaluate_policy, make_baselines

SETS = ("cubes", "cylinders", "novel")


def _score(policy_of, envs) -> dict[str, float]:
    return {f"sim/{o}": evaluate_policy(policy_of(e), e, num_scenes=10,
                                        picks_per_scene=4).success_rate
            for o, e in envs.items()}


def main(arm: str) -> None:
    runs = sorted(Path(f"runs/studies/lite_paper/{arm}").glob("[0-9]*"),
                  key=lambda p: int(p.name))
    cfg = OmegaConf.load(runs[0] / "config.yaml")
    envs = {o: make_eval_env(cfg, "sim", o) for o in SETS}
    out = {}
    if arm == "sim_to_real":
        for name, factory in make_baselines(("heuristic",)).items():
            out[name] = _score(factory, envs)
    for run in runs:
        if not (run / "final.pt").exists():
            continue
        actor = load_policy(run, "real")
        out[f"seed{run.name}"] = _score(lambda env, a=actor: a, envs)
        print(arm, run.name, out[f"seed{run.name}"], flush=True)
    path = Path(f"benchmarks/results/lite_paper/sim_cells_{arm}.json")
    path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])

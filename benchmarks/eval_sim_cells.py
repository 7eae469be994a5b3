"""The final real agent of each lite_paper run, frozen and greedy, on the sim cells (cubes, cylinders,
novel; 10 held-out scenes x 4 picks), and the depth heuristic on the same scenes.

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

arm = sys.argv[1]; out = {}
runs = sorted(Path(f"runs/studies/lite_paper/{arm}").glob("[0-9]*"), key=lambda p: int(p.name))
cfg = OmegaConf.load(runs[0] / "config.yaml")
envs = {o: make_eval_env(cfg, "sim", o) for o in ("cubes", "cylinders", "novel")}
if arm == "sim_to_real":
    for name, f in make_baselines(("heuristic",)).items():
        out[name] = {f"sim/{o}": evaluate_policy(f(e), e, num_scenes=10, picks_per_scene=4).success_rate for o, e in envs.items()}
for r in runs:
    if not (r / "final.pt").exists(): continue
    actor = load_policy(r, "real")
    out[f"seed{r.name}"] = {f"sim/{o}": evaluate_policy(actor, e, num_scenes=10, picks_per_scene=4).success_rate for o, e in envs.items()}
    print(arm, r.name, out[f"seed{r.name}"], flush=True)
json.dump(out, open(f"benchmarks/results/lite_paper/sim_cells_{arm}.json", "w"), indent=1)

"""Novel objects: evaluate a trained real agent, greedily, on cubes, cylinders and irregular shapes
(paper: ~80 % on novel objects).

    python recipes/novel_objects.py train_run=runs/csar/<run>   # evaluate a finished csar run
    python recipes/novel_objects.py                             # train one (csar default), evaluate
    python recipes/novel_objects.py preset=smoke                # < 1 min

Results: <out_dir>/csar_novel_objects.{json,csv,png} (greedy success per object set and seed).
"""

import csv
import inspect
import math
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.experiments import build_agents, run_experiment, write_json
from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.experiments.frozen_eval import load_final_agent_state
from csar_torchrl.experiments.plotting import plot_bars
from csar_torchrl.experiments.recipe_config import compose_recipe_config
from csar_torchrl.experiments.run_dir import has_checkpoint
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.training.evaluate import evaluate_policy

CSAR_CONFIG = Path(__file__).resolve().parent / "config" / "csar"


@hydra.main(config_path="config/novel_objects", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("novel_objects", cfg)
    torch.set_num_threads(int(cfg.num_threads))
    out = Path(cfg.out_dir)
    run = Path(cfg.train_run) if cfg.train_run else out / "train"
    if cfg.train_run:
        csar_cfg = OmegaConf.load(run / "config.yaml")
    else:
        again = "resume=true" if has_checkpoint(run) else "overwrite=true"  # an interrupted one
        csar_cfg = compose_recipe_config(CSAR_CONFIG, [
            f"preset={cfg.csar_preset}", *cfg.csar_overrides, f"run_dir={run}", again])
        validate_recipe_config("csar", csar_cfg)
        if not (run / "final.pt").is_file():
            run_experiment(csar_cfg)
    state = load_final_agent_state(run, "real")
    env_name = cfg.eval_env
    if env_name == "auto":  # the real env, if it can place other objects; else the sim env
        target = get_class(csar_cfg.env.real._target_)
        # signature of __init__: EnvBase's metaclass hides the class's own signature
        params = inspect.signature(target.__init__).parameters
        env_name = "real" if cfg.object_set_key in params else "sim"
        if env_name == "sim":
            print(f"{target.__name__} has no {cfg.object_set_key!r} argument: evaluating the real "
                  "agent in the sim env (same heightmap grid) on each object set")
    results = {}
    jobs = [(f"{o} ({env_name} env)", OmegaConf.merge(csar_cfg.env[env_name],
                                                      {cfg.object_set_key: o}))
            for o in cfg.object_sets]
    if env_name == "sim":  # reference: the robot the agent was trained on, with its cubes
        jobs.insert(0, ("cubes (real env)", csar_cfg.env.real))
    for object_set, env_cfg in jobs:
        env = instantiate(env_cfg)
        (agent,) = build_agents(csar_cfg, env.action_spec, 1)
        agent.load_state_dict(state)
        results[object_set] = [
            evaluate_policy(agent, env, num_scenes=math.ceil(int(cfg.num_picks) / 5),
                            picks_per_scene=5, seed_stream=int(s)).success_rate
            for s in cfg.seeds]
        print(f"{object_set:<20} greedy success {np.mean(results[object_set]):.2f} "
              f"(seeds {list(cfg.seeds)}: {', '.join(f'{v:.2f}' for v in results[object_set])})")
        env.close()
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "csar_novel_objects.json", {
        "train_run": str(run), "eval_env": env_name, "num_picks": int(cfg.num_picks),
        "seeds": list(cfg.seeds),
        "success": results, "mean": {k: float(np.mean(v)) for k, v in results.items()},
        "machine": machine_info()})
    with open(out / "csar_novel_objects.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object_set", "seed", "greedy_success", "num_picks"])
        for k, v in results.items():
            w.writerows([k, s, f"{x:.4f}", cfg.num_picks]
                        for s, x in zip(cfg.seeds, v, strict=True))
    png = plot_bars(results, out / "csar_novel_objects.png",
                    title="real agent, greedy, novel objects")
    print(f"results: {out / 'csar_novel_objects.json'}, plot: {png}")


if __name__ == "__main__":
    main()

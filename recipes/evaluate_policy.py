"""Frozen greedy evaluation of a trained policy against the baselines, on held-out scenes.

    python recipes/evaluate_policy.py run_dir=runs/csar/<run>              # its real agent
    python recipes/evaluate_policy.py run_dir=runs/csar/<run> robot=sim0 step=150
    python recipes/evaluate_policy.py                                      # baselines only
    python recipes/evaluate_policy.py preset=smoke                         # < 1 min
    python recipes/evaluate_policy.py csar_preset=reference \
        'csar_overrides=["env.real.reality_gap=2"]' cells=[real]   # baselines, another cell
    python recipes/evaluate_policy.py run_dir=... d4_average=true avoid_failed_radius=2
    python recipes/evaluate_policy.py run_dir=... seal_rim_radius=cell   # + the seal filter
    python recipes/evaluate_policy.py run_dir=... porous_fraction=0.3    # porous objects

Every policy (the run's agent, loaded with ``load_policy``: BatchNorm in eval mode, greedy, no
learning; uniform random; the depth heuristic; the ground-truth oracle) picks on the same
held-out scenes (seeds >= 2**31, never a training seed) of every cell (``sim`` / ``real`` x
object set). Results: <out_dir>/eval.{json,md,png}: success, 95 % Wilson interval, per-scene
spread, retry rate. See docs/evaluation.md.
"""

from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.experiments import write_json
from csar_torchrl.experiments.frozen_eval import (
    cell_rim_radius,
    evaluate_cells,
    format_table,
    load_policy,
    plot_eval_table,
)
from csar_torchrl.experiments.recipe_config import compose_recipe_config
from csar_torchrl.experiments.studies import machine_info
from csar_torchrl.training.evaluate import make_baselines

CSAR_CONFIG = Path(__file__).resolve().parent / "config" / "csar"


def with_porous_cells(env_cfg, fraction) -> DictConfig:
    """A copy of ``env_cfg`` whose sim and real cells make ``fraction`` of their objects
    porous."""
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) \
            or not 0 <= fraction < 1:
        raise ValueError(f"porous_fraction must be null or a number in [0, 1), got {fraction!r}.")
    env_cfg = OmegaConf.create(OmegaConf.to_container(env_cfg, resolve=True))
    for kind in ("sim", "real"):
        if kind in env_cfg.env:
            env_cfg.env[kind].porous_fraction = float(fraction)
    return env_cfg


@hydra.main(config_path="config/evaluate_policy", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(int(cfg.num_threads))
    policies = {}
    if cfg.run_dir:
        run = Path(cfg.run_dir)
        env_cfg = OmegaConf.load(run / "config.yaml")  # the cells of the run's own envs
        kwargs = dict(step=cfg.step, averaged=cfg.averaged, d4_average=cfg.d4_average)
        name = f"{cfg.robot} ({run.name})"
        rim = cfg.seal_rim_radius
        if rim is None:
            policies[name] = load_policy(run, cfg.robot, **kwargs)
        else:
            if rim != "cell" and (isinstance(rim, bool) or not isinstance(rim, (int, float))):
                raise ValueError(f"seal_rim_radius must be null, 'cell' or the cup's rim radius "
                                 f"in metres (e.g. 0.013), got {rim!r}.")
            # built per cell: "cell" reads each simulated cell's own cup
            policies[f"{name} + seal filter"] = lambda env: load_policy(
                run, cfg.robot, seal_margin=float(cfg.seal_margin), **kwargs,
                seal_rim_radius=cell_rim_radius(env) if rim == "cell" else float(rim))
        out = Path(cfg.out_dir or run / "eval")
    else:
        env_cfg = compose_recipe_config(CSAR_CONFIG, [f"preset={cfg.csar_preset}",
                                                      *cfg.csar_overrides])
        out = Path(cfg.out_dir or "runs/evaluate_policy")
    if cfg.porous_fraction is not None:
        env_cfg = with_porous_cells(env_cfg, cfg.porous_fraction)
    policies.update(make_baselines(list(cfg.baselines)))
    res = evaluate_cells(policies, env_cfg, robots=list(cfg.cells),
                         object_sets=list(cfg.object_sets), num_scenes=int(cfg.num_scenes),
                         picks_per_scene=int(cfg.picks_per_scene),
                         seed_stream=int(cfg.seed_stream),
                         avoid_failed_radius=float(cfg.avoid_failed_radius), progress=print)
    table = format_table(res)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.md").write_text(table + "\n")
    write_json(out / "eval.json", {"config": OmegaConf.to_container(cfg, resolve=True),
                                   "results": res, "machine": machine_info()})
    png = plot_eval_table(res, out / "eval.png")
    print(table)
    print(f"results: {out / 'eval.json'}, plot: {png}")


if __name__ == "__main__":
    main()

"""Sim-only pre-training of one pixel-wise DQN suction agent (CSAR paper, section IV).

One simulated UR5 picks cubes; after every pick the agent trains on the newest transition plus
replayed ones (paper, Algorithm 1). Training stops when the windowed suction success rate
reaches ``train.success_target`` (paper: 0.5) or after ``train.max_steps`` steps. It is strategy
``sim_only`` of the one training runner (:func:`csar_torchrl.training.train`), so logs,
checkpoints, resume and seeding are those of every other recipe.

    python recipes/pretrain_sim.py                     # default CPU config
    python recipes/pretrain_sim.py preset=smoke        # < 1 min end-to-end check
    python recipes/pretrain_sim.py resume=true         # continue the run in run_dir
    python recipes/pretrain_sim.py agent.lr=1e-3 run_dir=runs/lr1e-3

The run folder (``run_dir``, else hydra's ``hydra.run.dir``, default
``runs/pretrain_sim/seed<seed>``) holds ``config.yaml`` (resolved), ``logs/`` (CSV scalars:
``logs/pretrain_sim/scalars/sim0/*.csv``), ``checkpoints/`` (the runner's atomic checkpoints:
agent, replay, RNG, every ``train.checkpoint_every`` steps), ``level_<target>.pt`` (the agent
the step the target was reached), ``final.pt``, ``metrics.json``, ``plots/`` and
``final_net.pt`` (the network alone, for :class:`~csar_torchrl.modules.SuctionNet`).
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.experiments import train
from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.experiments.run_dir import (
    RESUME_OPERATIONAL,
    prepare_run_dir,
    resolve_run_dir,
    write_run_config,
)
from csar_torchrl.training import load_checkpoint, save_checkpoint

# may differ on resume: max_steps extends the budget
OPERATIONAL = (*RESUME_OPERATIONAL, "train.max_steps")


def train_config(cfg: DictConfig) -> DictConfig:
    """This recipe's config in the sections :func:`~csar_torchrl.training.train` reads."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    return OmegaConf.create({
        "num_sim": 1, "parallel_envs": False, "progress": True,
        "consensus": {"order": "cta", "every": 1},  # one agent: nothing is mixed
        "env": {"sim": {"_target_": "csar_torchrl.envs.SimUR5Env", **plain["env"],
                        "device": plain["device"]}},
        "net": {"_target_": "csar_torchrl.modules.SuctionNet", **plain["net"],
                "heightmap_size": plain["env"]["heightmap_size"]},
        "agent": {**plain["agent"], "device": plain["device"]},
        "metrics": {"window": plain["train"]["success_window"],
                    "threshold": plain["train"]["success_target"]},
        "checkpoint": {"every": plain["train"]["checkpoint_every"], "keep": 2,
                       "env_resync": "rebuild", "clean_on_finish": False},
        "logger": {"backend": plain["logger"]["backend"], "exp_name": "pretrain_sim"},
    })


@hydra.main(config_path="config/pretrain_sim", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    validate_recipe_config("pretrain_sim", cfg)  # before any work
    torch.set_num_threads(cfg.num_threads)
    resume = bool(cfg.resume)
    run_dir = prepare_run_dir(resolve_run_dir(cfg.run_dir, resume=resume), recipe="pretrain_sim",
                              resume=resume, overwrite=bool(cfg.overwrite))
    write_run_config(run_dir, cfg, resume=resume, allow=cfg.resume_allow_changes,
                     operational=OPERATIONAL)
    target = float(cfg.train.success_target)
    summary = train(train_config(cfg), strategy="sim_only", run_dir=run_dir,
                    total_steps=int(cfg.train.max_steps), seed=int(cfg.seed), levels=[target],
                    level_dir=run_dir, resume=resume)
    net = load_checkpoint(run_dir / "final.pt")["agents"][0]["net"]
    save_checkpoint(run_dir / "final_net.pt", {"net": net,
                                                "config": OmegaConf.to_container(cfg.net)})
    result = {"steps": summary["steps"], "success_window": summary["final_success"]["sim0"],
              "reached_target": f"{target:.2f}" in summary["levels_reached"],
              "run_dir": str(run_dir)}
    print(result)
    return result


if __name__ == "__main__":
    main()

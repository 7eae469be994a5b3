"""Sim-only pre-training of one pixel-wise DQN suction agent (CSAR paper, section IV).

One simulated UR5 picks cubes; after every pick the agent trains on the newest transition plus
replayed ones (paper, Algorithm 1). Training stops when the windowed suction success rate
reaches ``train.success_target`` (paper: 0.5) or after ``train.max_steps`` steps.

    python recipes/pretrain_sim.py                     # default CPU config
    python recipes/pretrain_sim.py preset=smoke        # < 1 min end-to-end check
    python recipes/pretrain_sim.py resume=true         # continue the run in run_dir
    python recipes/pretrain_sim.py agent.lr=1e-3 run_dir=runs/lr1e-3

The run folder (``run_dir``) holds ``config.yaml`` (resolved), ``logs/`` (CSV scalars),
``checkpoint/`` (network, target, optimizer, replay, epsilon, step, RNG) and ``final_net.pt``.
"""

from __future__ import annotations

import collections
import random
import shutil
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import step_mdp
from tqdm import tqdm

from csar_torchrl.envs import SimUR5Env
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import (
    PixelDQNAgent,
    load_agent_checkpoint,
    save_agent_checkpoint,
    save_checkpoint,
)


def make_logger(cfg: DictConfig, run_dir: Path):
    if cfg.logger.backend == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger("pretrain_sim", log_dir=str(run_dir / "logs"))
    if cfg.logger.backend == "tensorboard":
        try:
            from torchrl.record.loggers.tensorboard import TensorboardLogger

            return TensorboardLogger("pretrain_sim", log_dir=str(run_dir / "logs"))
        except ImportError as err:
            raise ValueError(
                "logger.backend=tensorboard needs the tensorboard package: "
                "pip install 'csar_torchrl[tensorboard]' (or use logger.backend=csv)."
            ) from err
    raise ValueError(f"logger.backend must be 'csv' or 'tensorboard', got {cfg.logger.backend!r}.")


@hydra.main(config_path="config/pretrain_sim", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    torch.set_num_threads(cfg.num_threads)
    run_dir = Path(cfg.run_dir)
    ckpt_dir = run_dir / "checkpoint"
    has_ckpt = (ckpt_dir / "state.pt").exists()
    if has_ckpt and not cfg.resume:
        if not cfg.overwrite:
            raise ValueError(
                f"{run_dir} already holds a checkpoint; pass resume=true to continue it, "
                "overwrite=true to start over, or another run_dir=..."
            )
        shutil.rmtree(ckpt_dir)
    if cfg.resume and not has_ckpt:
        raise ValueError(f"resume=true but there is no checkpoint in {ckpt_dir}; drop resume.")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    env = SimUR5Env(**cfg.env, seed=cfg.seed, device=cfg.device)
    net = SuctionNet(**cfg.net, heightmap_size=cfg.env.heightmap_size)
    agent = PixelDQNAgent(net, action_spec=env.action_spec, device=cfg.device,
                          storage_dir=run_dir / "replay_storage", **cfg.agent)
    window = collections.deque(maxlen=cfg.train.success_window)
    episode = 0
    if cfg.resume:
        extra = load_agent_checkpoint(ckpt_dir, agent)
        window.extend(bool(s) for s in extra["window"])
        episode = int(extra["episode"]) + 1  # the sim scene is not checkpointed: new episode
        env.set_seed(cfg.seed + 7919 * episode)
    logger = make_logger(cfg, run_dir)

    def success_rate() -> float:
        return sum(window) / len(window) if window else 0.0

    def checkpoint() -> None:
        save_agent_checkpoint(ckpt_dir, agent, include_replay=cfg.train.save_replay,
                              extra={"window": list(window), "episode": episode})

    td = env.reset()
    bar = tqdm(total=cfg.train.max_steps, initial=agent.step, desc="pretrain_sim")
    reached = len(window) == window.maxlen and success_rate() >= cfg.train.success_target
    while agent.step < cfg.train.max_steps and not reached:
        td = agent.act(td)                      # epsilon-greedy pixel
        td = env.step(td)                       # pick; reward, success, next heightmaps
        agent.add(td)                           # into replay (the newest transition)
        out = agent.train_step()                # newest + replay -> Huber TD -> SGD step
        window.append(bool(td["next", "suction_success"]))
        reached = len(window) == window.maxlen and success_rate() >= cfg.train.success_target

        if agent.step % cfg.logger.log_every == 0:
            logger.log_scalar("success_window", success_rate(), step=agent.step)
            logger.log_scalar("reward", float(td["next", "reward"]), step=agent.step)
            logger.log_scalar("loss", out["loss"], step=agent.step)
            logger.log_scalar("epsilon", out["epsilon"], step=agent.step)
        bar.update(1)
        bar.set_postfix(step=agent.step, success=f"{success_rate():.2f}",
                        eps=f"{agent.epsilon:.3f}")
        if agent.step % cfg.train.checkpoint_every == 0:
            checkpoint()

        td = step_mdp(td)
        if bool(td["done"]):
            episode += 1
            td = env.reset()
    bar.close()
    checkpoint()
    save_checkpoint(run_dir / "final_net.pt", {"net": agent.net.state_dict(),
                                                "config": OmegaConf.to_container(cfg.net)})
    env.close()
    result = {"steps": agent.step, "success_window": success_rate(), "reached_target": reached,
              "run_dir": str(run_dir)}
    print(result)
    return result


if __name__ == "__main__":
    main()

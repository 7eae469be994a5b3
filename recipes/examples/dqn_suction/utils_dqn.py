"""Builders for ``dqn_suction.py`` (TorchRL sota-implementations layout: the script is the
algorithm, the pieces are built here)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl._utils import get_available_device
from torchrl.data import LazyTensorStorage, PrioritizedSampler, TensorDictReplayBuffer
from torchrl.envs import (
    Compose,
    EnvBase,
    ExplorationType,
    RewardSum,
    StepCounter,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.record.loggers import Logger, get_logger

from csar_torchrl.atomic_io import atomic_write
from csar_torchrl.envs import SimUR5Env
from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.modules import SuctionNet, make_exploration_module, make_q_actor
from csar_torchrl.objectives import make_dqn_loss, make_target_updater

# Rewards above this in an l2 loss make the gradient scale with the reward itself. Measured with
# this script (seed 0, 32x32, SGD lr 1e-4, no gradient clipping): l2 on the paper's 0..2000
# rewards reached a loss of 5e25 by frame 31 and an infinite gradient norm at frame 111, with
# windowed success 0.0 at frame 150 (Huber: 0.74). Clipping at norm 10 kept it finite.
L2_MAX_SCALED_REWARD = 10.0


def validate_config(cfg: DictConfig, *, example: str = "dqn_suction") -> None:
    """The recipes' check of every key, type and range (``EXAMPLE_SCHEMAS[example]``), before
    any env is built.

    Raises:
        ConfigError: naming each unknown key (with the closest known one) and each bad value.
    """
    validate_recipe_config(example, cfg)


def resolve_device(cfg: DictConfig) -> torch.device:
    """``cfg.device``, or TorchRL's ``get_available_device()`` when null (as sota's configs)."""
    return torch.device(cfg.device) if cfg.device else get_available_device()


def with_episode_stats(env: EnvBase) -> TransformedEnv:
    """``env`` with ``RewardSum`` (``"episode_reward"``) and ``StepCounter`` (``"step_count"``)."""
    return TransformedEnv(env, Compose(RewardSum(), StepCounter()))


def make_env(cfg: DictConfig, *, seed: int, device: torch.device) -> TransformedEnv:
    """The simulated UR5 (``cfg.env`` holds SimUR5Env keyword arguments) on ``device``, with
    episode reward and length (:func:`with_episode_stats`)."""
    env = SimUR5Env(**OmegaConf.to_container(cfg.env, resolve=True), seed=seed, device=device)
    return with_episode_stats(env)


def episode_stats(data: TensorDictBase, prefix: str = "train/") -> dict[str, float]:
    """Mean ``episode_reward`` and ``episode_length`` of the episodes that end in ``data`` (the
    ``RewardSum`` / ``StepCounter`` keys, read at ``("next", "done")``); ``{}`` when none does."""
    done = data["next", "done"]
    if not done.any():
        return {}
    return {f"{prefix}episode_reward": data["next", "episode_reward"][done].mean().item(),
            f"{prefix}episode_length": data["next", "step_count"][done].float().mean().item()}


def make_policies(cfg: DictConfig, env: EnvBase, *, device: torch.device):
    """``(greedy_actor, exploring_policy, egreedy_module)`` over one SuctionNet on ``device``."""
    net = SuctionNet(**cfg.net, heightmap_size=env.heightmap_shape).to(device)
    use_mask = bool(cfg.env.action_mask)
    actor = make_q_actor(net, action_spec=env.action_spec, use_action_mask=use_mask)
    egreedy = make_exploration_module(
        action_spec=env.action_spec, eps_init=cfg.collector.eps_start,
        eps_end=cfg.collector.eps_end, annealing_num_steps=cfg.collector.annealing_frames,
        use_action_mask=use_mask,
    ).to(device)
    return actor, TensorDictSequential(actor, egreedy), egreedy


def check_loss_scale(loss_function: str, reward_scale: float, max_reward: float) -> None:
    """Warns when an l2 TD loss would see rewards far outside its stable range."""
    scaled = abs(reward_scale * max_reward)
    if not math.isfinite(scaled) or reward_scale <= 0:
        raise ValueError(f"loss.reward_scale must be a finite number > 0, got {reward_scale}.")
    if loss_function == "l2" and scaled > L2_MAX_SCALED_REWARD:
        warnings.warn(
            f"loss_function='l2' with rewards up to {scaled:g} after reward_scale={reward_scale:g}"
            ": the squared TD error diverges on the paper's 0..2000 rewards (infinite gradients "
            "within ~100 steps without clipping). Use "
            f"loss.loss_function=smooth_l1 (Huber, the paper's), or scale the rewards to <= "
            f"{L2_MAX_SCALED_REWARD:g} (loss.reward_scale={1.0 / max_reward:g} maps "
            f"{max_reward:g} to 1).",
            UserWarning, stacklevel=2,
        )


def make_loss(cfg: DictConfig, actor, env: EnvBase):
    """TorchRL ``DQNLoss`` (TD0, delayed target) and its target updater."""
    check_loss_scale(cfg.loss.loss_function, cfg.loss.reward_scale, env.reward_fn(True, 0.0))
    loss = make_dqn_loss(actor, gamma=cfg.loss.gamma, loss_function=cfg.loss.loss_function)
    updater = make_target_updater(loss, kind="hard", every=cfg.loss.hard_update_every)
    return loss, updater


def make_replay_buffer(cfg: DictConfig, *, device: torch.device) -> TensorDictReplayBuffer:
    """The replay on ``device`` (TD-error priorities when ``cfg.buffer.prioritized``)."""
    sampler = (PrioritizedSampler(cfg.buffer.buffer_size, alpha=0.6, beta=0.4)
               if cfg.buffer.prioritized else None)
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer.buffer_size, device=device),
        sampler=sampler, batch_size=cfg.buffer.batch_size,
        priority_key="td_error",
    )


def make_optimizer(cfg: DictConfig, actor) -> torch.optim.Optimizer:
    params = list(actor.parameters())  # the very Parameters the DQNLoss trains
    if cfg.optim.optimizer == "sgd":
        return torch.optim.SGD(params, lr=cfg.optim.lr, momentum=cfg.optim.momentum)
    if cfg.optim.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.optim.lr)
    raise ValueError(f"optim.optimizer must be 'sgd' or 'adam', got {cfg.optim.optimizer!r}.")


def flat_config(cfg: DictConfig) -> dict:
    """``{"env.heightmap_size": 32, ...}``: the whole config as logger hyper-parameters."""
    out = {}

    def walk(node, prefix):
        for key, value in node.items():
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            else:
                out[f"{prefix}{key}"] = value

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return out


def make_logger(cfg: DictConfig, run_dir: Path) -> Logger | None:
    """A TorchRL logger under ``run_dir`` (csv, tensorboard or wandb), hyper-parameters logged."""
    if not cfg.logger.backend:
        return None
    hparams = flat_config(cfg)
    wandb_kwargs = {"project": cfg.logger.project_name, "group": cfg.logger.group_name,
                    "mode": cfg.logger.mode, "config": hparams}
    logger = get_logger(cfg.logger.backend, logger_name=str(run_dir / "logs"),
                        experiment_name=cfg.logger.exp_name, wandb_kwargs=wandb_kwargs)
    logger.log_hparams(hparams)
    return logger


def run_folder(cfg: DictConfig) -> Path:
    """``cfg.run_dir`` if set, else hydra's output folder (``hydra.run.dir``)."""
    if cfg.run_dir:
        return Path(cfg.run_dir)
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


@torch.no_grad()
def evaluate(env: EnvBase, actor, num_episodes: int) -> dict[str, float]:
    """Greedy episodes with ``env.rollout``: success rate and mean return."""
    actor.eval()
    successes, returns = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(num_episodes):
            roll = env.rollout(env.max_steps or 30, actor, break_when_any_done=True)
            successes.append(roll["next", "suction_success"].float().mean().item())
            returns.append(roll["next", "reward"].sum().item())
    return {"eval/success": sum(successes) / len(successes),
            "eval/return": sum(returns) / len(returns)}


def save_model(path: Path, actor) -> Path:
    """Writes the net's ``state_dict`` atomically (load with ``torch.load(weights_only=True)``)."""
    return atomic_write(path, lambda f: torch.save(actor.state_dict(), f))

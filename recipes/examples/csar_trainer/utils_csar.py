"""Builders for ``csar_trainer.py``: M suction agents, one env each, in one TorchRL ``Trainer``.

Batch layout: a ``SerialEnv``/``ParallelEnv`` of M envs yields collector batches ``[M, T]``;
they are stored as ``[T, M]`` (one replay element = one step of all M agents), so a sample is
``[B, M]`` and agent ``k`` trains on ``sample[:, k]``, its own experience.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv

from csar_torchrl.atomic_io import atomic_write
from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, Topology
from csar_torchrl.envs import SimUR5Env
from csar_torchrl.modules import SuctionNet, make_exploration_module, make_q_actor
from csar_torchrl.objectives import make_dqn_loss, make_target_updater

# validation, device, logging, run folder and the l2 check are shared with the single-agent one
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dqn_suction"))
from utils_dqn import (  # noqa: E402
    check_loss_scale,
    make_logger,
    resolve_device,
    run_folder,
    validate_config,
    with_episode_stats,
)

__all__ = ["check_loss_scale", "make_logger", "resolve_device", "run_folder", "validate_config",
           "make_env", "make_agents", "make_replay_buffer", "save_nets", "EpisodeStats",
           "PerAgentPolicy", "MultiAgentDQNLoss"]


def make_env(cfg: DictConfig, *, device: torch.device) -> TransformedEnv:
    """M simulated UR5s on ``device`` (agent k's env seeded ``seed + k``), batch ``[M]``, with
    episode reward and length (``RewardSum`` / ``StepCounter``)."""
    kwargs = OmegaConf.to_container(cfg.env, resolve=True)
    fns = [functools.partial(SimUR5Env, **kwargs, seed=cfg.seed + k, device=device)
           for k in range(cfg.agents.num_agents)]
    batched = ParallelEnv if cfg.agents.parallel_envs else SerialEnv
    return with_episode_stats(batched(cfg.agents.num_agents, fns, device=device))


class EpisodeStats:
    """A Trainer log op: mean reward and length of the last ``window`` finished episodes.

    A window, not this batch's episodes: the Trainer logs a key only every ``log_interval``
    frames, so a batch in which episodes end is often not one it logs.

    Keyword Args:
        window: finished episodes (of all agents) the means are taken over.
    """

    def __init__(self, *, window: int = 10) -> None:
        self.window = int(window)
        self.rewards: list[float] = []
        self.lengths: list[int] = []

    def __call__(self, batch: TensorDictBase) -> dict[str, float]:
        done = batch["next", "done"]
        self.rewards = (self.rewards + batch["next", "episode_reward"][done].tolist())[
            -self.window:]
        self.lengths = (self.lengths + batch["next", "step_count"][done].tolist())[
            -self.window:]
        if not self.rewards:
            return {}
        return {"episode_reward": sum(self.rewards) / len(self.rewards),
                "episode_length": sum(self.lengths) / len(self.lengths)}


class PerAgentPolicy(TensorDictModuleBase):
    """Agent ``k``'s greedy actor acts in env ``k`` (``td[k]``), then one epsilon-greedy."""

    def __init__(self, actors, egreedy) -> None:
        super().__init__()
        self.actors = nn.ModuleList(actors)
        self.egreedy = egreedy
        self.in_keys = list(actors[0].in_keys)
        self.out_keys = list(actors[0].out_keys)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        outs = [a(td[k].select(*self.in_keys)) for k, a in enumerate(self.actors)]
        td.update(torch.stack(outs, 0).select(*self.out_keys))
        return self.egreedy(td)


class MultiAgentDQNLoss(nn.Module):
    """M stock ``DQNLoss``es; agent k's on ``batch[:, k]``. The Trainer sums the "loss_*"."""

    def __init__(self, losses, *, reward_scale: float = 1.0) -> None:
        super().__init__()
        self.losses = nn.ModuleList(losses)
        self.reward_scale = float(reward_scale)

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        out = {}
        for k, loss in enumerate(self.losses):
            sub = batch[:, k].clone(False)
            sub.set(("next", "reward"), sub["next", "reward"] * self.reward_scale)
            out[f"loss_agent{k}"] = loss(sub)["loss"]
        return TensorDict(out, batch_size=[])


def make_agents(cfg: DictConfig, env, *, device: torch.device):
    """Nets (on ``device``), greedy actors, the exploring per-agent policy, the mixer, losses,
    target updaters.

    The mixer is built before the losses, so each ``DQNLoss`` sees the mixer's tensors."""
    m = cfg.agents.num_agents
    spec = env.action_spec[0]  # Categorical(H*W) of one env
    h, w = env.observation_spec["depth_heightmap"].shape[-2:]
    nets = [SuctionNet(**cfg.net, heightmap_size=(h, w)).to(device) for _ in range(m)]
    topology = getattr(Topology, cfg.consensus.topology)(m)
    mixer = ConsensusMixer(nets, topology)
    hook = ConsensusHook(mixer, order=cfg.consensus.order, every=cfg.consensus.every)
    actors = [make_q_actor(net, action_spec=spec) for net in nets]
    egreedy = make_exploration_module(
        action_spec=env.action_spec, eps_init=cfg.collector.eps_start,
        eps_end=cfg.collector.eps_end, annealing_num_steps=cfg.collector.annealing_frames,
    ).to(device)
    check_loss_scale(cfg.loss.loss_function, cfg.loss.reward_scale, 2000.0)
    losses = [make_dqn_loss(a, gamma=cfg.loss.gamma, loss_function=cfg.loss.loss_function)
              for a in actors]
    updaters = [make_target_updater(loss, every=cfg.loss.hard_update_every) for loss in losses]
    loss = MultiAgentDQNLoss(losses, reward_scale=cfg.loss.reward_scale)
    return nets, actors, PerAgentPolicy(actors, egreedy), egreedy, mixer, hook, loss, updaters


def make_replay_buffer(cfg: DictConfig, *, device: torch.device) -> TensorDictReplayBuffer:
    """The shared replay on ``device``: one element is one step of all M agents."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer.buffer_size, device=device),
        batch_size=cfg.buffer.batch_size)


def save_nets(path: Path, nets) -> Path:
    """All agents' ``state_dict``s, written atomically (``torch.load(weights_only=True)``)."""
    state = {f"agent{k}": net.state_dict() for k, net in enumerate(nets)}
    return atomic_write(path, lambda f: torch.save(state, f))


"""M TorchRL DQN agents on CartPole-v1 that reach consensus on their Q-networks.

A stock TorchRL DQN loop (after ``sota-implementations/dqn/dqn_cartpole.py``: collector ->
``rb.extend`` -> ``greedy.step`` -> sample / loss / backward / step / target update), run for M
agents side by side. Consensus is the lines marked ``# consensus``: build a
:class:`ConsensusMixer` over the agents' Q-networks, a :class:`ConsensusHook` on their
optimizers, and compute every agent's backward before any optimizer steps (CTA mixes between
the two; ATC after the steps).

Run::

    python recipes/consensus_cartpole.py                                    # 4 agents, ring, CTA
    python recipes/consensus_cartpole.py preset=smoke                       # a few seconds
    python recipes/consensus_cartpole.py consensus.order=atc consensus.topology=complete
    python recipes/consensus_cartpole.py consensus.enabled=false            # independent agents
"""

from __future__ import annotations

from dataclasses import dataclass

import hydra
import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Composite, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import (
    ExplorationType,
    RewardSum,
    StepCounter,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.envs.libs.gym import GymEnv
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, Topology
from csar_torchrl.experiments.config_validation import validate_recipe_config


def make_env(env_name: str, seed: int) -> TransformedEnv:
    env = TransformedEnv(GymEnv(env_name, device="cpu"))
    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    env.set_seed(seed)
    return env


@dataclass
class DQNAgent:
    """Everything one stock TorchRL DQN learner owns."""

    model: QValueActor
    greedy: EGreedyModule
    loss: DQNLoss
    optimizer: torch.optim.Optimizer
    target_updater: HardUpdate
    replay_buffer: TensorDictReplayBuffer
    collector: Collector


def make_agent(cfg: DictConfig, seed: int) -> DQNAgent:
    torch.manual_seed(seed)
    env = make_env(cfg.env.env_name, seed)
    action_spec = env.action_spec
    mlp = MLP(
        in_features=env.observation_spec["observation"].shape[-1],
        out_features=action_spec.space.n,
        num_cells=list(cfg.model.num_cells),
        activation_class=torch.nn.ReLU,
    )
    model = QValueActor(mlp, spec=Composite(action=action_spec), in_keys=["observation"])
    greedy = EGreedyModule(
        spec=action_spec,
        annealing_num_steps=cfg.collector.annealing_frames,
        eps_init=cfg.collector.eps_start,
        eps_end=cfg.collector.eps_end,
    )
    loss = DQNLoss(value_network=model, loss_function="l2", delay_value=True)
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    collector = Collector(
        create_env_fn=env,
        policy=TensorDictSequential(model, greedy),
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames,
        init_random_frames=cfg.collector.init_random_frames,
        device="cpu",
        storing_device="cpu",
    )
    collector.set_seed(seed)
    return DQNAgent(
        model=model,
        greedy=greedy,
        loss=loss,
        optimizer=torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr),
        target_updater=HardUpdate(loss, value_network_update_interval=cfg.loss.hard_update_freq),
        replay_buffer=TensorDictReplayBuffer(
            storage=LazyTensorStorage(cfg.buffer.buffer_size), batch_size=cfg.buffer.batch_size
        ),
        collector=collector,
    )


def evaluate(model: QValueActor, env_name: str, num_episodes: int, seed: int) -> float:
    env = make_env(env_name, seed)
    rewards = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(num_episodes):
            td = env.rollout(500, model, break_when_any_done=True)
            rewards.append(td["next", "reward"].sum().item())
    env.close()
    return sum(rewards) / len(rewards)


def train(cfg: DictConfig) -> dict:
    """Train ``cfg.agents.num_agents`` DQN agents; returns metrics and the built objects."""
    validate_recipe_config("consensus_cartpole", cfg)
    m = cfg.agents.num_agents
    agents = [make_agent(cfg, cfg.seed + k) for k in range(m)]

    mixer = hook = None
    if cfg.consensus.enabled:  # consensus: mix the M online Q-networks through their optimizers
        topology = getattr(Topology, cfg.consensus.topology)(m)
        mixer = ConsensusMixer([a.model for a in agents], topology, steps=cfg.consensus.steps)
        hook = ConsensusHook(mixer, order=cfg.consensus.order, every=cfg.consensus.every)
        hook.register_optimizer(*[a.optimizer for a in agents])
    initial_disagreement = mixer.disagreement() if mixer is not None else None

    frames, num_updates, log_at = 0, 0, cfg.logger.log_interval
    episode_rewards: list[list[float]] = [[] for _ in range(m)]
    for batches in zip(*[a.collector for a in agents], strict=True):
        for k, (agent, data) in enumerate(zip(agents, batches, strict=True)):
            data = data.reshape(-1)
            agent.replay_buffer.extend(data)
            agent.greedy.step(data.numel())
            episode_rewards[k] += data["next", "episode_reward"][data["next", "done"]].tolist()
        frames += batches[0].numel()
        if frames < cfg.collector.init_random_frames:
            continue
        for _ in range(cfg.loss.num_updates):
            # every agent's gradient at psi_t first (consensus: CTA mixes before the steps) ...
            for agent in agents:
                agent.optimizer.zero_grad()
                agent.loss(agent.replay_buffer.sample())["loss"].backward()
            # ... then the steps (the hook mixes before the first for CTA / after the last for ATC)
            for agent in agents:
                agent.optimizer.step()
            for agent in agents:  # after the (ATC) mix, so every target copies mixed params
                agent.target_updater.step()
            num_updates += 1
        if frames >= log_at:
            log_at += cfg.logger.log_interval
            recent = [sum(r[-10:]) / max(1, len(r[-10:])) for r in episode_rewards]
            extra = f" disagreement {mixer.disagreement():.3g}" if mixer is not None else ""
            print(f"frames/agent {frames}: episode reward (last 10) "
                  f"{[round(r, 1) for r in recent]}{extra}", flush=True)
    for agent in agents:
        agent.collector.shutdown()

    eval_rewards = [
        evaluate(a.model, cfg.env.env_name, cfg.eval.num_episodes, cfg.seed + 1000 + k)
        for k, a in enumerate(agents)
    ]
    print(f"eval reward per agent: {eval_rewards}", flush=True)
    return {
        "frames_per_agent": frames,
        "num_updates": num_updates,
        "num_mixes": hook.num_mixes if hook is not None else 0,
        "initial_disagreement": initial_disagreement,
        "final_disagreement": mixer.disagreement() if mixer is not None else None,
        "eval_reward": eval_rewards,
        "agents": agents,
        "mixer": mixer,
        "hook": hook,
    }


@hydra.main(config_path="config/consensus_cartpole", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()

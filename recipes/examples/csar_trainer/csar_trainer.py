"""M suction agents with consensus in one TorchRL ``Trainer`` (the project's ``ConsensusHook``).

Each agent has its own simulated UR5 (one env of a ``SerialEnv``/``ParallelEnv``), its own
SuctionNet, ``DQNLoss`` and target network; one optimizer steps all of them. Per optimizer step
the Trainer computes every agent's loss on its own replayed transitions, one backward, then:

    CTA (the paper):  psi <- W psi - alpha * grad   the hook mixes in the optimizer's pre-step
    ATC:              psi <- W (psi - alpha * grad) the hook mixes as the "post_optim" op

and the target networks copy the (mixed) nets afterwards. The config is checked (keys, types,
ranges) before any env is built; README.md next to this file lists the options and what is
logged. Run::

    python recipes/examples/csar_trainer/csar_trainer.py
    python recipes/examples/csar_trainer/csar_trainer.py preset=smoke      # seconds
    python recipes/examples/csar_trainer/csar_trainer.py consensus.order=atc agents.num_agents=3
    python recipes/examples/csar_trainer/csar_trainer.py device=cpu progress=false
"""

from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig
from torchrl import timeit
from torchrl.collectors import Collector
from torchrl.trainers import (
    LogScalar,
    LogTiming,
    ReplayBufferTrainer,
    TargetNetUpdaterHook,
    Trainer,
)
from utils_csar import (
    EpisodeStats,
    make_agents,
    make_env,
    make_logger,
    make_replay_buffer,
    resolve_device,
    run_folder,
    save_nets,
    validate_config,
)


@hydra.main(config_path="", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_config(cfg, example="csar_trainer")  # before any work: bad keys / values named
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    device = resolve_device(cfg)
    run_dir = run_folder(cfg)
    timeit.erase()  # this run's timings only (the Trainer times every registered op)

    env = make_env(cfg, device=device)
    nets, actors, policy, egreedy, mixer, hook, loss_module, target_updaters = make_agents(
        cfg, env, device=device)
    optimizer = torch.optim.SGD(loss_module.parameters(), lr=cfg.optim.lr,
                                momentum=cfg.optim.momentum)
    collector = Collector(
        env, policy, frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames, init_random_frames=None, device=device,
        storing_device=device, auto_register_policy_transforms=False,
    )
    trainer = Trainer(
        collector=collector, total_frames=cfg.collector.total_frames, frame_skip=1,
        optim_steps_per_batch=cfg.loss.num_updates, loss_module=loss_module,
        optimizer=optimizer, logger=make_logger(cfg, run_dir), clip_grad_norm=True,
        clip_norm=cfg.optim.max_grad_norm, progress_bar=cfg.progress, seed=cfg.seed,
        log_interval=cfg.logger.log_interval, save_trainer_interval=10**12,
    )

    # The Trainer's ops, named: it times each one under its name (logged as time/hook/<name>)
    def to_replay_layout(batch):  # [M, T] batches -> [T, M] replay elements: samples [B, M]
        return batch.transpose(0, 1).contiguous()

    def train_mode():
        for actor in actors:
            actor.train()

    def act_mode():  # act with BatchNorm running statistics
        for actor in actors:
            actor.eval()

    def anneal_epsilon():
        egreedy.step(cfg.collector.frames_per_batch)

    def log_epsilon(batch):
        return {"epsilon": float(egreedy.eps)}

    trainer.register_op("batch_process", to_replay_layout)
    replay = ReplayBufferTrainer(make_replay_buffer(cfg, device=device),
                                 flatten_tensordicts=False)
    trainer.register_op("batch_process", replay.extend)
    trainer.register_op("process_optim_batch", replay.sample)
    trainer.register_op("pre_optim_steps", train_mode)
    hook.register(trainer)  # consensus: CTA on the optimizer's pre-step, ATC as "post_optim"
    for k, updater in enumerate(target_updaters):  # after the hook: targets copy mixed nets
        TargetNetUpdaterHook(updater).register(trainer, name=f"target_net_updater{k}")
    trainer.register_op("post_steps", act_mode)
    trainer.register_op("post_steps", anneal_epsilon)
    trainer.register_op("pre_steps_log", LogScalar(("next", "suction_success"), "success",
                                                   log_pbar=True))
    trainer.register_op("pre_steps_log", LogScalar(("next", "reward"), "reward"))
    trainer.register_op("pre_steps_log", log_epsilon)
    trainer.register_op("pre_steps_log", EpisodeStats(window=10))  # RewardSum / StepCounter
    trainer.register_op("post_steps_log", LogTiming(prefix="time"))  # timeit of every op

    act_mode()
    disagreement0 = mixer.disagreement()
    trainer.train()
    collector.shutdown()  # also closes the envs
    mixer.verify()  # every net still reads the mixer's tensors
    save_nets(run_dir / "final_nets.pt", nets)
    print(f"mixes {hook.num_mixes}  disagreement {disagreement0:.4g} -> "
          f"{mixer.disagreement():.4g}  device {device}  -> {run_dir}")


if __name__ == "__main__":
    main()

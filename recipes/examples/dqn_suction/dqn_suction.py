"""Single-agent pixel DQN on the simulated UR5 (TorchRL sota-implementations style).

collect (``Collector``) -> ``rb.extend`` -> ``egreedy.step`` -> {sample, loss, backward, step,
priorities, target update} -> log. Every piece is a stock TorchRL part or a thin builder from
``csar_torchrl`` (see ``utils_dqn.py``); the config is checked (keys, types, ranges) before any
env is built. README.md next to this file lists the options and what is logged.

Run::

    python recipes/examples/dqn_suction/dqn_suction.py
    python recipes/examples/dqn_suction/dqn_suction.py preset=smoke          # seconds
    python recipes/examples/dqn_suction/dqn_suction.py device=cpu logger.backend=tensorboard
    python recipes/examples/dqn_suction/dqn_suction.py logger.backend=wandb logger.mode=offline
    python recipes/examples/dqn_suction/dqn_suction.py hydra.run.dir=runs/dqn/seed1 seed=1
"""

from __future__ import annotations

import hydra
import torch
import tqdm
from omegaconf import DictConfig
from torchrl import timeit
from torchrl.collectors import Collector
from utils_dqn import (
    episode_stats,
    evaluate,
    make_env,
    make_logger,
    make_loss,
    make_optimizer,
    make_policies,
    make_replay_buffer,
    resolve_device,
    run_folder,
    save_model,
    validate_config,
)


@hydra.main(config_path="", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_config(cfg)  # before any work: a bad key or value names itself in a second
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    device = resolve_device(cfg)
    run_dir = run_folder(cfg)

    env = make_env(cfg, seed=cfg.seed, device=device)
    test_env = make_env(cfg, seed=cfg.seed + 10_000, device=device)
    actor, policy, egreedy = make_policies(cfg, env, device=device)
    loss_module, target_updater = make_loss(cfg, actor, env)
    optimizer = make_optimizer(cfg, actor)
    replay_buffer = make_replay_buffer(cfg, device=device)
    logger = make_logger(cfg, run_dir)

    collector = Collector(
        create_env_fn=env, policy=policy, frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames,
        init_random_frames=cfg.collector.init_random_frames, device=device,
        storing_device=device, auto_register_policy_transforms=False,
    )
    collector.set_seed(cfg.seed)

    frames, last_log, last_test, successes, last_eval = 0, 0, 0, [], {}
    timeit.erase()  # this run's timings only
    pbar = tqdm.tqdm(total=collector.total_frames, disable=not cfg.progress)
    c_iter, total_iter = iter(collector), len(collector)
    actor.eval()  # act with BatchNorm running statistics (one heightmap per step)
    for i in range(total_iter):
        with timeit("collect"):
            data = next(c_iter)
        pbar.update(data.numel())
        data = data.reshape(-1)
        with timeit("rb_extend"):
            replay_buffer.extend(data)
        egreedy.step(data.numel())
        frames += data.numel()
        successes += data["next", "suction_success"].flatten().tolist()
        log = episode_stats(data)  # RewardSum / StepCounter of the episodes that ended
        if frames >= cfg.collector.init_random_frames:
            timeit.mark_start("train")
            actor.train()
            for _ in range(cfg.loss.num_updates):
                batch = replay_buffer.sample()
                # r * reward_scale inside the loss only; the replay keeps the env's rewards
                batch.set(("next", "reward"), batch["next", "reward"] * cfg.loss.reward_scale)
                loss = loss_module(batch)["loss"]
                optimizer.zero_grad()
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(actor.parameters(),
                                                           cfg.optim.max_grad_norm)
                optimizer.step()
                replay_buffer.update_tensordict_priority(batch)  # |Q - Y| -> priorities
                target_updater.step()
            actor.eval()
            log.update({"train/loss": loss.item(), "train/grad_norm": grad_norm.item()})
            timeit.mark_end("train")
        if frames - last_log >= cfg.logger.log_interval:
            last_log = frames
            window = successes[-cfg.logger.success_window:]
            log.update({"train/success": sum(window) / len(window),
                        "train/reward": data["next", "reward"].mean().item(),
                        "train/epsilon": float(egreedy.eps)})
            log.update(timeit.todict(prefix="time"))  # mean seconds per call of each phase
            pbar.set_postfix(success=log["train/success"], eps=log["train/epsilon"])
        if frames - last_test >= cfg.logger.test_interval or i == total_iter - 1:
            last_test = frames  # the last batch always evaluates, once
            with timeit("eval"):
                last_eval = evaluate(test_env, actor, cfg.logger.num_test_episodes)
            log.update(last_eval)
        if logger is not None:
            for key, value in log.items():
                logger.log_scalar(key, value, step=frames)
        collector.update_policy_weights_()

    pbar.close()
    collector.shutdown()
    save_model(run_dir / "final_net.pt", actor)
    print(f"frames {frames}  final greedy success {last_eval['eval/success']:.2f}  "
          f"device {device}  -> {run_dir}")
    test_env.close()


if __name__ == "__main__":
    main()

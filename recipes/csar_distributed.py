"""Distributed CSAR: one agent + one robot per process, consensus over torch.distributed.

    # one machine, 4 agents (1 real + 3 sim), gloo on CPU / NCCL on GPUs, loopback only:
    torchrun --nproc-per-node=4 --master-addr=127.0.0.1 --master-port=29500 \
        recipes/csar_distributed.py
    torchrun --nproc-per-node=3 --master-addr=127.0.0.1 recipes/csar_distributed.py preset=smoke
    # restart on a failure, resuming every rank from the newest common checkpoint:
    torchrun --nproc-per-node=4 --max-restarts=3 --master-addr=127.0.0.1 \
        recipes/csar_distributed.py run_dir=runs/csar_distributed/exp1

Rank ``real_rank`` (default 0) drives ``env.real``, every other rank a ``env.sim``. Each
iteration every rank picks with its robot, back-propagates its TD loss, and mixes its suction
net with its graph neighbours' (DistributedConsensusMixer, CTA or ATC) before/after the
optimizer step. Launching across machines, faults, restarts and the security note (no
authentication, no encryption: trusted private networks only): README.md, "Distributed". The
per-rank loop: csar_torchrl/experiments/distributed_run.py.
"""

import os

import hydra
from omegaconf import DictConfig

from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.experiments.distributed_run import main as run_rank


@hydra.main(config_path="config/csar_distributed", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("csar_distributed", cfg)  # before pre-training and rendezvous
    summary = run_rank(cfg)
    if int(os.environ.get("RANK", "0")) == 0:
        lost = f" (lost {summary['dropped']})" if summary["dropped"] else ""
        print(f"distributed CSAR done: {summary['world_size']} ranks {summary['robots']}{lost}, "
              f"{summary['steps']} steps (resumed from {summary['resumed_from']}); final "
              "windowed success: "
              + ", ".join(f"{n} {v:.2f}" for n, v in summary["final_success"].items())
              + f"\nrun folder: {summary['run_dir']}")


if __name__ == "__main__":
    main()

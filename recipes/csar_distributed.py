"""Distributed CSAR: one agent + one robot per process, consensus over torch.distributed.

    # one machine, 4 agents (1 real + 3 sim), gloo on CPU / NCCL on GPUs, loopback only:
    python recipes/csar_distributed.py launch.nproc=4
    python recipes/csar_distributed.py launch.nproc=3 preset=smoke
    # torchrun (its store listens on every interface: accept it on a firewalled machine);
    # restart on a failure, resuming every rank from the newest common checkpoint:
    torchrun --nproc-per-node=4 --max-restarts=3 --master-addr=127.0.0.1 \
        recipes/csar_distributed.py dist.allow_exposed_store=true \
        run_dir=runs/csar_distributed/exp1

Rank ``real_rank`` (default 0) drives ``env.real``, every other rank a ``env.sim``. Each
iteration every rank picks with its robot, back-propagates its TD loss, and mixes its suction
net with its graph neighbours' (DistributedConsensusMixer, CTA or ATC) before/after the
optimizer step. Launching across machines, faults, restarts and the security note (no
authentication, no encryption: trusted private networks only): docs/distributed.md. The
per-rank loop: csar_torchrl/experiments/distributed_run.py; ``launch.nproc=M`` starts the M ranks
on 127.0.0.1 (csar_torchrl/experiments/launch.py) and waits for them.
"""

import os
import sys

import hydra
from omegaconf import DictConfig

from csar_torchrl.experiments.config_validation import validate_recipe_config
from csar_torchrl.experiments.distributed_run import main as run_rank
from csar_torchrl.experiments.launch import launch, launched_rank


@hydra.main(config_path="config/csar_distributed", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("csar_distributed", cfg)  # before pre-training and rendezvous
    nproc = cfg.get("launch", {}).get("nproc")
    if nproc and not launched_rank():  # the launcher: start the ranks, wait, exit with theirs
        if "RANK" in os.environ:
            raise ValueError(f"launch.nproc={nproc} but RANK is set: this process is a rank of "
                             "another launcher (torchrun?). Fix: drop launch.nproc there.")
        if cfg.dist.get("master_addr") not in (None, "127.0.0.1", "localhost"):
            raise ValueError(f"launch.nproc runs every rank on 127.0.0.1; dist.master_addr="
                             f"{cfg.dist.master_addr} is not. Fix: drop dist.master_addr, or "
                             "launch across machines as in docs/distributed.md.")
        sys.exit(launch(sys.argv, nproc=int(nproc), master_port=cfg.dist.get("master_port"),
                        kill_on_failure=not cfg.dist.get("degraded", False)))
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

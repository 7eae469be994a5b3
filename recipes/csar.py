"""CSAR: N simulated UR5s + 1 real UR5 learn suction together, mixed by consensus.

    python recipes/csar.py                      # 3 sim + 1 real (simulated hardware), ~10 min CPU
    python recipes/csar.py preset=smoke         # < 1 min
    python recipes/csar.py num_sim=2 seed=1 consensus.order=atc consensus.topology=complete
    python recipes/csar.py resume=true          # continue the newest run of this recipe

Phase 1 (cached): sim-only pre-training until the windowed sim success reaches
``pretrain.level`` (0.5, the paper's best). Phase 2: every agent starts from that model; each
iteration all robots pick, every agent trains on its newest transition + replay, and the nets are
mixed with W = I - L of the graph (default: the real robot at the centre of a star, connected
with every sim robot; Metropolis weights). See csar_torchrl/training/csar.py for the iteration.
"""

import hydra
from omegaconf import DictConfig

from csar_torchrl.experiments import format_summary, run_experiment


@hydra.main(config_path="config/csar", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    summary = run_experiment(cfg, recipe="csar")
    print(format_summary(summary))


if __name__ == "__main__":
    main()

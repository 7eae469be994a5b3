"""CSAR: N simulated UR5s + 1 real UR5 learn suction together, mixed by consensus.

    python recipes/csar.py                      # 3 sim + 1 real (simulated hardware), ~15 min CPU
    python recipes/csar.py preset=smoke         # < 1 min
    python recipes/csar.py num_sim=2 seed=1 consensus.order=atc consensus.topology=complete
    python recipes/csar.py resume=true          # continue the newest run of this recipe
    python recipes/csar.py --multirun seed=0,1,2 num_sim=1,3   # a study: one run folder a job
    python recipes/csar.py --multirun +study=num_sim           # an ablation (config/csar/study/)

Phase 1 (cached): sim-only pre-training until the windowed sim success reaches
``pretrain.level`` (0.5, the paper's best). Phase 2: every agent starts from that model; each
iteration all robots pick, every agent trains on its newest transition + replay, and the nets are
mixed with W = I - L of the graph (default: the real robot at the centre of a star, connected
with every sim robot; Metropolis weights). See csar_torchrl/training/csar.py for the iteration.

Under ``--multirun`` every job writes its run folder in hydra's sweep folder
(``<hydra.sweep.dir>/<job number>``); ``recipes/study_report.py <sweep dir>`` groups them into a
study table (the ``+study=...`` configs write it at the end). A sweep re-launched with
``hydra.sweep.dir=<its folder>`` skips finished jobs and resumes interrupted ones.
"""

import hydra
from omegaconf import DictConfig

from csar_torchrl.experiments import format_summary, run_experiment
from csar_torchrl.experiments.multirun import continue_multirun_job


@hydra.main(config_path="config/csar", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    cfg, finished = continue_multirun_job(cfg)  # a re-launched sweep: skip / resume its jobs
    summary = finished if finished is not None else run_experiment(cfg, recipe="csar")
    print(format_summary(summary))


if __name__ == "__main__":
    main()

# @package _global_
# Study: sim-to-real (fine-tune the pre-trained model on the real robot alone, no consensus;
# paper Fig. 4) against sim-and-real (CSAR), optionally the shared-replay baseline.
#   python recipes/csar.py --multirun +study=sim_to_real                  # 2 strategies x 3 seeds
#   python recipes/csar.py --multirun +study=sim_to_real strategy=sim_to_real,sim_and_real,shared_replay
#   python recipes/csar.py --multirun +study=sim_to_real preset=smoke seed=0   # < 1 min
# Every strategy starts from the same cached pre-trained model (pretrain.level); the report:
# <sweep dir>/csar_sim_to_real.{json,csv,png}.
hydra:
  sweeper:
    params:
      strategy: sim_to_real,sim_and_real
      seed: 0,1,2
  sweep:
    dir: ${runs_root}/studies/csar_sim_to_real/${now:%Y%m%d-%H%M%S}
  callbacks:
    study_report:
      _target_: csar_torchrl.experiments.multirun.StudyReport
      name: csar_sim_to_real
      title: "Sim-and-real vs sim-to-real"

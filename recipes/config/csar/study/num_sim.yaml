# @package _global_
# Study: number of simulated agents (paper Fig. 5: 1, 2, 3 sim + 1 real; beyond it: 5, 7).
#   python recipes/csar.py --multirun +study=num_sim                      # 5 x 3 seeds
#   python recipes/csar.py --multirun +study=num_sim num_sim=1,2,3 seed=0,1,2,3
#   python recipes/csar.py --multirun +study=num_sim preset=smoke num_sim=1,2 seed=0   # < 1 min
# One csar run a job in <sweep dir>/<job>; the report: <sweep dir>/csar_num_sim.{json,csv,png}.
hydra:
  sweeper:
    params:               # the variants first, then the seeds (jobs grouped by variant)
      num_sim: 1,2,3,5,7
      seed: 0,1,2
  sweep:
    dir: ${runs_root}/studies/csar_num_sim/${now:%Y%m%d-%H%M%S}
  callbacks:
    study_report:
      _target_: csar_torchrl.experiments.multirun.StudyReport
      name: csar_num_sim
      title: "CSAR: number of sim agents"

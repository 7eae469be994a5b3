# @package _global_
# Study: sim pre-training level before CSAR (paper Fig. 6: 0.3, 0.5, 0.7, 0.9; 0.5 best).
#   python recipes/csar.py --multirun +study=pretrain                     # 4 levels x 3 seeds
#   python recipes/csar.py --multirun +study=pretrain pretrain.level=0.5,0.9 seed=0
#   python recipes/csar.py --multirun +study=pretrain preset=smoke pretrain.level=0.2,0.3 seed=0
# The pre-trained models come from one cached sim-only pre-training (pretrain.cache_dir), saved
# the first step the windowed sim success reaches each level of pretrain.levels; the report:
# <sweep dir>/csar_pretrain.{json,csv,png}.
hydra:
  sweeper:
    params:
      pretrain.level: 0.3,0.5,0.7,0.9
      seed: 0,1,2
  sweep:
    dir: ${runs_root}/studies/csar_pretrain/${now:%Y%m%d-%H%M%S}
  callbacks:
    study_report:
      _target_: csar_torchrl.experiments.multirun.StudyReport
      name: csar_pretrain
      title: "CSAR: sim pre-training level"

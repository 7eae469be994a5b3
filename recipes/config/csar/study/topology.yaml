# @package _global_
# Study: consensus graph (complete, star, ring, line) and order (CTA vs ATC).
#   python recipes/csar.py --multirun +study=topology                     # 4 x 2 x 3 seeds
#   python recipes/csar.py --multirun +study=topology consensus.topology=star,ring consensus.order=cta
#   python recipes/csar.py --multirun +study=topology preset=smoke consensus.topology=star,ring \
#       consensus.order=cta seed=0                                        # < 1 min
# star: the real robot at the centre, connected with every sim robot (the paper's figure).
# Metropolis weights on every graph; the report: <sweep dir>/csar_topology.{json,csv,png}.
hydra:
  sweeper:
    params:
      consensus.topology: complete,star,ring,line
      consensus.order: cta,atc
      seed: 0,1,2
  sweep:
    dir: ${runs_root}/studies/csar_topology/${now:%Y%m%d-%H%M%S}
  callbacks:
    study_report:
      _target_: csar_torchrl.experiments.multirun.StudyReport
      name: csar_topology
      title: "CSAR: topology and order"

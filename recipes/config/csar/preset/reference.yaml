# @package _global_
# The studies' reference config: every study of docs/results.md below "The paper's findings on
# the paper's protocol" (the frozen evaluations, the ablations, the reality-gap and self-weight
# sweeps, ...) trained on it plus its own overrides. It is the recipe's default until
# 2026-12-17: every agent explores uniformly and the sims train on `mixed`, the scenes they
# pre-train on. The recipe's default since is this preset plus the variant
# local_0.5_sims_hard's overrides (docs/results.md, "The default since 2026-12-17"):
#   python recipes/csar.py preset=reference seed=0                            # a run of it
#   python recipes/csar.py preset=reference seed=0 num_sim=1 run_dir=runs/bench_frozen_eval/seed0-num_sim_1
# A committed part's `--override [+]K=V` (benchmarks/results/frozen_eval_parts/) is `++K=V` here.
# The real agent has no exploration of its own and the pre-training no scenes of its own: they
# follow agent.explore_local_fraction and env.sim.object_set (what an override of those
# changes); `++real_agent.explore_local_fraction=0.0` / `++pretrain.env_sim.object_set=mixed`
# set them apart. Frozen greedy evaluation as the studies ran it: the real agent and sim0 on
# the real cell's cubes (100 picks) every 135 real steps, i.e. at the middle and the end.
defaults:
  - default
  - _self_
agent:
  explore_local_fraction: 0.0
real_agent:
  explore_local_fraction: ${agent.explore_local_fraction}
env:
  sim:
    object_set: mixed
pretrain:
  env_sim:
    object_set: ${env.sim.object_set}
frozen_eval:
  every: 135
  robots: [real, sim0]
  cells: [real]
  object_sets: [cubes]
  at_start: false
  keep_policies: false
  num_scenes: 20
  picks_per_scene: 5

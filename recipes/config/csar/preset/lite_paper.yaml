# @package _global_
# The paper's protocol (Liu et al., ICRA 2023, section IV) at the CPU scale: lite net, 64x64.
#   python recipes/csar.py preset=lite_paper seed=0                      # CSAR, 3 sim + 1 real
#   python recipes/csar.py preset=lite_paper seed=0 strategy=sim_to_real
# Every agent trains on cubes only: the sims on 5 cm cubes in pre-training and in CSAR, the
# real robot on its 6.5 cm cubes; cylinders and novel shapes are families no agent trained on,
# scored at the end. Epsilon 0.5 -> 0.1 over the 270 real steps with the paper's uniform picks.
# The start is the pre-training stopped at a level of frozen greedy success on held-out sim
# cubes (not windowed online success). The real agent and sim0 are scored frozen and greedy on
# held-out real-cell cubes at step 0 and every 15 real steps, and each scored policy is kept.
# What the CPU scale changes against the paper, and why: docs/training.md, "The paper's
# protocol at the CPU scale".
env:
  sim:
    object_set: cubes
    object_size: 0.05
  real:
    # 2 of the real cell's 6 cubes are porous (pale; no cup seals on them). On the plain cube
    # cell depth alone is enough: every start, even 10 pre-training steps, picks 0.80-0.875 of
    # real cubes frozen and greedy (so no curve can show learning speed); with 2 porous cubes
    # the start picks 0.375-0.475 and a perfect policy still 1.0 (4 sealable cubes for the 4
    # picks of a held-out scene). docs/training.md, "The paper's protocol at the CPU scale".
    porous_fraction: 0.34
agent:
  explore_local_fraction: 0.0   # the paper's uniform epsilon picks
  annealing_num_steps: 270      # epsilon 0.5 -> 0.1 over the 270 real steps
real_agent: {}
pretrain:
  level: 0.5                    # the paper's pre-training level
  level_measure: frozen         # greedy success on held-out sim cubes (pretrain.frozen)
  seed: ${mod:${seed},3}        # three pre-training seeds; a study's seeds pair across them
  env_sim:
    object_set: cubes
frozen_eval:
  every: 15
  robots: [real, sim0]
  cells: [real]
  object_sets: [cubes]
  final_object_sets: [cylinders, novel]
  at_start: true
  keep_policies: true
  num_scenes: 10                # x 4 = 40 picks a point
  picks_per_scene: 4

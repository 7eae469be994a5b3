# @package _global_
# Smoke test: 2 sim + 1 real, 32x32 heightmaps, a few dozen steps; < 1 min on CPU.
num_sim: 2
total_steps: 12
# Plumbing, not learning: the earlier default's fast learner (stride-4 lite net, no augmentation,
# sim on cubes, uniform exploration) reaches the 0.3 pre-training level within 60 steps; the
# default's does not.
net:
  heightmap_size: 32
  lite_stride: 4
env:
  sim:
    object_set: cubes
agent:
  augment: false
  explore_local_fraction: 0.0  # uniform picks find the cubes faster from scratch
  replay_capacity: 200
  batch_size: 2
  annealing_num_steps: 20
pretrain:
  level: 0.3
  max_steps: 60
  agent:
    replay_capacity: 200
  env_sim:
    object_set: cubes
metrics:
  window: 5
checkpoint:
  every: 5
progress: false

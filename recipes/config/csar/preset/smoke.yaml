# @package _global_
# Smoke test: 2 sim + 1 real, 32x32 heightmaps, a few dozen steps; < 1 min on CPU.
num_sim: 2
total_steps: 12
net:
  heightmap_size: 32
agent:
  replay_capacity: 200
  batch_size: 2
  annealing_num_steps: 20
pretrain:
  level: 0.3
  max_steps: 60
  agent:
    replay_capacity: 200
metrics:
  window: 5
checkpoint:
  every: 5
progress: false

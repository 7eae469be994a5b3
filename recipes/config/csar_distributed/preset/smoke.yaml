# @package _global_
# Smoke test: 32x32 heightmaps, no pre-training, 12 steps; ~12 s for 3 ranks on 2 CPU cores.
total_steps: 12
net:
  heightmap_size: 32
env:
  real:
    camera_resolution: [160, 90]
agent:
  replay_capacity: 50
  batch_size: 2
  annealing_num_steps: 20
pretrain:
  level: null
metrics:
  window: 5
  disagreement_every: 5
checkpoint:
  every: 5
dist:
  timeout_s: 30
log_every: 5

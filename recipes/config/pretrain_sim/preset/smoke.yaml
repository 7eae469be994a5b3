# @package _global_
# Smoke test: a few steps of the whole pipeline (env, agent, logging, checkpoint), < 1 min on CPU.
env:
  heightmap_size: 16
  heightmap_resolution: 0.028
  num_objects: 3
net:
  lite_width: 4
agent:
  batch_size: 2
  annealing_num_steps: 10
  replay_capacity: 100
train:
  max_steps: 12
  success_window: 5
  checkpoint_every: 5

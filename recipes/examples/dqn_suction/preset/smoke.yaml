# @package _global_
# A few seconds: the whole pipeline on a 16x16 grid (used by tests/recipes/test_examples.py).
#   python recipes/examples/dqn_suction/dqn_suction.py preset=smoke
env:
  heightmap_size: 16
  heightmap_resolution: 0.028
  num_objects: 4
  max_steps: 5
net:
  lite_width: 4
collector:
  total_frames: 12
  frames_per_batch: 2
  init_random_frames: 2
  annealing_frames: 6
buffer:
  buffer_size: 100
  batch_size: 4
logger:
  log_interval: 4
  test_interval: 6

# @package _global_
# Seconds: 2 agents on a 16x16 grid (used by tests/recipes/test_examples.py).
#   python recipes/examples/csar_trainer/csar_trainer.py preset=smoke
agents:
  num_agents: 2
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
  annealing_frames: 6
buffer:
  buffer_size: 100
  batch_size: 4
logger:
  log_interval: 4

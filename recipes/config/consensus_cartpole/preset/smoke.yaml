# @package _global_
# A few seconds: 3 agents, 120 frames each, updates start after 40 frames.
agents:
  num_agents: 3
collector:
  frames_per_batch: 10
  total_frames: 120
  init_random_frames: 40
  annealing_frames: 100
buffer:
  buffer_size: 500
  batch_size: 16
loss:
  hard_update_freq: 5
logger:
  log_interval: 40
eval:
  num_episodes: 1

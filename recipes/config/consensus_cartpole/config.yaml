# M TorchRL DQN agents on CartPole-v1 with consensus (recipes/consensus_cartpole.py).
# Hyper-parameters follow TorchRL's sota-implementations/dqn/config_cartpole.yaml, per agent.
defaults:
  - _self_
  - preset: default

seed: 0
env:
  env_name: CartPole-v1
agents:
  num_agents: 4
model:
  num_cells: [120, 84]
collector:
  frames_per_batch: 10        # per agent and iteration
  total_frames: 100_000       # per agent
  init_random_frames: 1_000
  eps_start: 1.0
  eps_end: 0.05
  annealing_frames: 50_000
buffer:
  buffer_size: 10_000
  batch_size: 128
optim:
  lr: 2.5e-4
loss:
  gamma: 0.99
  hard_update_freq: 50
  num_updates: 1
consensus:
  enabled: true
  topology: ring              # complete | ring | star | line
  order: cta                  # cta (the paper) | atc
  every: 1
  steps: 1
logger:
  log_interval: 5_000         # frames per agent between printed lines
eval:
  num_episodes: 3

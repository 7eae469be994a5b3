# DQN on the simulated UR5 suction task (recipes/examples/dqn_suction/dqn_suction.py), in the
# layout of TorchRL's sota-implementations/dqn. Override anything: `collector.total_frames=1000`.
# `preset=smoke`: a few seconds (preset/smoke.yaml). Checked before any work (unknown keys,
# types, ranges): csar_torchrl/experiments/config_validation.py, EXAMPLE_SCHEMAS.
defaults:
  - _self_
  - preset: default

seed: 0
device: null                # null: torchrl's get_available_device() (cuda:0 if any, else cpu)
num_threads: 1              # torch threads; 1 is fastest for the lite net on a shared CPU
run_dir: null               # null: hydra's output folder (hydra.run.dir); else this folder
progress: true              # tqdm progress bar (frames, ETA) on stderr

env:                        # csar_torchrl.envs.SimUR5Env keyword arguments
  heightmap_size: 32
  heightmap_resolution: 0.014   # 32 x 0.014 m = the paper's 0.448 m workspace
  camera: orthographic
  motion: kinematic
  num_objects: 10
  reward: graded            # the paper's 2000 / 1000 / 100 / 1
  max_steps: 30
  action_mask: false

net:                        # csar_torchrl.modules.SuctionNet keyword arguments
  variant: lite             # "paper": 2x ResNet-18 (22.4 M parameters, ~1 s per step on a CPU)
  lite_width: 16
  lite_stride: 2

collector:                  # torchrl.collectors.Collector
  total_frames: 300         # one frame = one pick
  frames_per_batch: 1
  init_random_frames: 0
  eps_start: 0.5            # the paper's 0.5 -> 0.1
  eps_end: 0.1
  annealing_frames: 150

buffer:                     # torchrl.data.TensorDictReplayBuffer
  buffer_size: 10000
  batch_size: 16
  prioritized: true         # TD-error priorities (PrioritizedSampler)

optim:
  optimizer: sgd            # sgd (momentum) learned reliably here; adam often froze on one pixel
  lr: 1.0e-4                # the paper's
  momentum: 0.9
  max_grad_norm: 10.0

loss:                       # torchrl.objectives.DQNLoss
  gamma: 0.5                # the paper's
  loss_function: smooth_l1  # Huber, the paper's; l2 needs rewards scaled to ~1 (see utils)
  reward_scale: 1.0         # rewards x this inside the loss only (the replay keeps the env's)
  hard_update_every: 10     # target copy after steps 10, 20, ... (= sota's hard_update_freq: 9)
  num_updates: 1            # optimizer steps per collected batch

logger:
  backend: csv              # csv | tensorboard | wandb | null (no logging)
  exp_name: dqn_suction
  project_name: csar_torchrl    # wandb project
  group_name: null              # wandb group
  mode: online                  # wandb mode: online | offline | disabled
  log_interval: 10          # frames between scalar logs
  test_interval: 100        # frames between greedy evaluations
  num_test_episodes: 1
  success_window: 50        # picks in the windowed training success rate

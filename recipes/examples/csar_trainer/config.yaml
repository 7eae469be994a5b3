# M suction agents + consensus in one TorchRL Trainer (recipes/examples/csar_trainer/).
# `preset=smoke`: a few seconds (preset/smoke.yaml). Checked before any work (unknown keys,
# types, ranges): csar_torchrl/experiments/config_validation.py, EXAMPLE_SCHEMAS.
defaults:
  - _self_
  - preset: default

seed: 0
device: null                # null: torchrl's get_available_device() (cuda:0 if any, else cpu)
num_threads: 1
run_dir: null               # null: hydra's output folder (hydra.run.dir); else this folder
progress: true              # tqdm progress bar (frames, ETA) on stderr

agents:
  num_agents: 4             # one simulated UR5 each
  parallel_envs: false      # true: ParallelEnv (one process per env); false: SerialEnv

env:                        # csar_torchrl.envs.SimUR5Env keyword arguments (every agent)
  heightmap_size: 32
  heightmap_resolution: 0.014
  camera: orthographic
  motion: kinematic
  num_objects: 10
  max_steps: 30

net:                        # csar_torchrl.modules.SuctionNet keyword arguments
  variant: lite
  lite_width: 16
  lite_stride: 2

consensus:                  # csar_torchrl.consensus
  topology: complete        # Topology.<name>(M): complete | ring | star | line | empty
  order: cta                # cta (the paper) | atc
  every: 1                  # mix every optimizer step

collector:
  total_frames: 1200        # frames of all agents together (300 picks each with 4 agents)
  frames_per_batch: 4       # one pick per agent per batch
  eps_start: 0.5
  eps_end: 0.1
  annealing_frames: 600

buffer:
  buffer_size: 10000        # steps of all M agents
  batch_size: 16            # replayed steps per optimizer step (each agent: 16 transitions)

optim:
  lr: 1.0e-4
  momentum: 0.9
  max_grad_norm: 10.0

loss:
  gamma: 0.5
  loss_function: smooth_l1  # Huber (the paper's); l2 needs rewards scaled to ~1
  reward_scale: 1.0
  hard_update_every: 10     # target copy after steps 10, 20, ... (= sota's hard_update_freq: 9)
  num_updates: 1            # optimizer steps per collected batch

logger:
  backend: csv              # csv | tensorboard | wandb | null
  exp_name: csar_trainer
  project_name: csar_torchrl
  group_name: null
  mode: online
  log_interval: 40          # frames between logs

# CSAR (Liu et al., ICRA 2023): N sim + 1 real UR5, consensus over their suction nets.
# Sizes are the CPU defaults (lite net, 64x64 heightmaps); the paper's sizes are in README.
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

seed: 0
num_threads: 1            # torch threads (2-core CPU shared: keep 1)
strategy: sim_and_real    # sim_only | sim_and_real | sim_to_real | shared_replay
num_sim: 3                # N simulated agents (+ 1 real)
total_steps: 270          # T, real-robot steps (paper: 270)
parallel_envs: false      # step the envs in threads (measured: README, "CSAR training")

env:
  sim:                    # SimUR5Env kwargs (PyBullet)
    _target_: csar_torchrl.envs.SimUR5Env
    heightmap_size: ${net.heightmap_size}
    heightmap_resolution: ${div:0.448,${net.heightmap_size}}  # 0.448 m workspace
    camera: orthographic   # paper: 640x480 pinhole; orthographic is exact and ~10x cheaper
    motion: kinematic      # paper-like arm motion: "physics"
    num_objects: 10
    object_size: 0.05
    object_set: cubes+cylinders+novel+l_shape+stepped  # CSAR's sims: 3 L-shapes and 2 stepped
                           # blocks of 10 objects, the shapes the Q-map gets wrong; they
                           # pre-train on `mixed` (pretrain.env_sim). docs/results.md, "Exploration"
  real:                   # RealUR5Env kwargs: simulated hardware with a reality gap by default
    _target_: csar_torchrl.envs.real.RealUR5Env
    _convert_: all
    heightmap_size: ${net.heightmap_size}
    heightmap_resolution: ${div:0.448,${net.heightmap_size}}
    camera_resolution: [320, 180]   # paper's Kinect: 1280x720 (~10x slower to render here)
    reality_gap: 1.0       # RealityGap scale: 0 none, 1 default (6.5 cm cubes, lens, noise, ...)
    num_objects: 6         # 10 cubes of 6.5 cm at 64x64: the robot reset finds no free spot

net:
  _target_: csar_torchrl.modules.SuctionNet
  variant: lite
  heightmap_size: 64
  lite_stride: 2          # Q-map cell 14 mm at 64x64 (stride 4: 28 mm, coarser than the 26 mm cup)

agent:                    # PixelDQNAgent kwargs
  gamma: 0.5
  lr: 1.0e-3              # paper 1e-4 (ResNet-18); the lite net learns ~5x faster at 1e-3
  optimizer: sgd
  momentum: 0.9
  eps_init: 0.5
  eps_end: 0.1
  annealing_num_steps: 100  # eps 0.5 -> 0.1 over the first 100 steps of each phase
  explore_local_fraction: 0.5  # share of the epsilon picks next to the greedy pixel (else uniform)
  explore_local_sigma: 1.5  # their offset's std, in heightmap pixels
  dense_reward_weight: 0.0  # > 0: sim agents also regress every pixel on the sim's reward map
                          # (needs env.sim.reward_map=true; docs/agent.md)
  target_update: hard
  target_update_interval: 10
  replay_capacity: 300     # >= T; checkpoints dump the whole storage
  batch_size: 8           # replayed transitions per step (+ the newest one)
  prioritized: true
  reward_scale: 5.0e-4    # 2000 -> 1 inside the Huber loss; every committed csar_* result
                          # used it (pretrain_sim's 1.0 is for its lr 1e-4: README)
  augment: true           # random flip / quarter turn of each replayed transition (RandomD4)
  average_decay: 0.98     # deploy / evaluate an EMA of the weights (~50 steps); 0: the last ones
  precision: auto         # fp32 | bf16 | auto: bf16 where native (docs/performance.md)

real_agent:               # agent overrides for the real robot's agent alone (the sims keep `agent`)
  explore_local_fraction: 0.0  # the real robot explores uniformly (local: no gain there, docs/results.md)

consensus:
  topology: star          # star (real robot at the centre) | complete | ring | line | empty
  weights: metropolis
  center_self_weight: null  # star: the real robot's own weight in W (null: Metropolis, 1/(N+1))
  order: cta              # cta (paper: psi <- W psi - alpha grad) | atc (W (psi - alpha grad))
  include_buffers: true   # also mix BatchNorm running statistics
  every: 1

pretrain:
  level: 0.5              # sim success to pre-train to; null: start from scratch
  levels: [0.3, 0.5, 0.7, 0.9]   # levels saved on the way (cached, reused by ablations)
  max_steps: 1500
  window: null            # picks the level is measured over (null: metrics.window, 20); one
                          # lucky 20-pick window can stop a pre-training early (docs/results.md)
  seed: 0                 # one pre-training shared by all seeds of a study
  level_measure: online   # online: windowed success while exploring | frozen: greedy success
                          # on held-out sim scenes (pretrain.frozen), what a level should mean
  frozen:                 # the frozen level measurement (level_measure: frozen)
    every: 10             # pre-training steps between two measurements
    object_set: cubes
    num_scenes: 10        # x picks_per_scene = picks per measurement
    picks_per_scene: 5
    seed_stream: 1        # held-out validation scenes (frozen_eval scores stream 0)
  agent:                  # agent overrides during pre-training
    replay_capacity: 1500
  env_sim:                # env.sim overrides during pre-training (other scenes than CSAR's)
    object_set: mixed     # 4 cubes, 3 cylinders, a prism, an L and a stepped block
  net: {}                 # net overrides during pre-training, e.g. {refine_width: 0} with
                          # net.refine_width=16: a Q-map refinement grown on the cached start
  cache_dir: runs/pretrained

metrics:
  window: 20              # windowed success over the last 20 attempts
  threshold: 0.8          # steps-to-threshold level (paper: 80 %)

checkpoint:
  every: 50               # checkpoint (and deterministic env reset) every 50 steps
  keep: 2
  env_resync: rebuild     # at checkpoints: rebuild (exact resume) | reseed | never (physical robot)
  clean_on_finish: false  # delete checkpoints/ once the run has finished

frozen_eval:              # frozen greedy eval on held-out scenes (docs/evaluation.md)
  every: 0                # 0: off; e.g. 50: every 50 steps and at the end (~100 picks a cell)
  robots: [real]          # whose agents are evaluated (real, sim0, ...)
  cells: [real]           # env kinds evaluated on: real | sim
  object_sets: [cubes, cylinders, novel]
  final_object_sets: []   # evaluated at the last step only (e.g. novel shapes of a cube curve)
  at_start: true          # also evaluate the start, at step 0, before any real step
  keep_policies: true     # keep each evaluated policy: load_policy(run_dir, "real", step=N)
  num_scenes: 20          # x picks_per_scene = picks per cell
  picks_per_scene: 5

logger:
  backend: csv            # csv | tensorboard | wandb | none (the config is logged as hparams)
  exp_name: csv           # W&B run name; sub-folder of logs/ for csv / tensorboard
  project_name: csar_torchrl   # W&B project
  group_name: null        # W&B group (e.g. one per study)
  mode: online            # W&B mode: online | offline | disabled

runs_root: runs
run_dir: null             # null: hydra's output folder (hydra.run.dir, default below)
resume: false             # continue run_dir (or the newest run under runs_root/csar)
resume_allow_changes: []  # keys that may differ from the run's config.yaml on resume
overwrite: false          # run_dir holds a finished/killed run: delete its outputs, start over
progress: true
callbacks: []             # extra runner ops: [{_target_: my.module.MyOp, ...}] (training/runner.py)

hydra:
  run:                    # the run folder unless run_dir is set: runs/csar/<timestamp>
    dir: ${if_null:${run_dir},${runs_root}/csar/${now:%Y%m%d-%H%M%S}}
  sweep:                  # --multirun: one run folder per job
    dir: ${runs_root}/csar/multirun-${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false

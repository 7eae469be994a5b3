# Distributed CSAR: one agent + one robot per process, consensus over torch.distributed.
# One machine: python recipes/csar_distributed.py launch.nproc=M (ranks on 127.0.0.1 only);
# several: torchrun per node (docs/distributed.md). M = number of agents (ranks). Sizes are the CPU defaults (lite net, 64x64 heightmaps).
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

seed: 0                   # rank r seeds its RNGs and env with derive_seed(seed, r)
num_threads: 1            # torch threads per rank (2-core CPU shared: keep 1)
total_steps: 270          # T, CSAR iterations (paper: 270 real-robot steps)
real_rank: 0              # rank driving env.real (the process on the robot's PC); null: all sim
real_host: null           # hostname of the robot's PC: refuse to start if real_rank runs elsewhere
device: auto              # auto: cuda:LOCAL_RANK when CUDA is available, else cpu

launch:
  nproc: null             # M: this command starts M ranks on 127.0.0.1 (store bound to loopback)
                          # and waits for them; null: this process is one rank (torchrun, by hand)

dist:
  backend: auto           # auto: nccl on cuda, gloo on cpu | gloo | nccl
  timeout_s: 300          # timeout of every collective in the loop: above the slowest real-robot
                          # step (+ checkpoint), since every mix waits for the slowest robot
  init_timeout_s: 1800    # waiting for every rank at start-up (pre-training runs before it)
  master_addr: null       # launches WITHOUT torchrun only: rank 0's address (default
  master_port: null       #   $MASTER_ADDR or 127.0.0.1, $MASTER_PORT or 29500); torchrun: its flags
  interface: null         # NIC for gloo/NCCL data (GLOO/NCCL_SOCKET_IFNAME); null: loopback when
                          # the master address is loopback. Non-loopback: trusted private nets only
  degraded: false         # true: when peers die, the survivors regroup, rebuild Metropolis weights
                          # on the remaining graph and go on (logged); needs the store's host
                          # alive (rank 0, or torchrun's agent) and a launcher that does not stop
                          # the survivors (one process per machine, or --max-restarts=0 per node)
  degraded_grace_s: 5     # survivors wait this long for each other before regrouping
  allow_exposed_store: false  # torchrun only: its store listens on every interface even with
                          # --master-addr=127.0.0.1, and the run refuses to start; true accepts
                          # it (firewalled machine). Loopback-only: launch without torchrun

env:
  sim:                    # SimUR5Env kwargs (PyBullet)
    _target_: csar_torchrl.envs.SimUR5Env
    heightmap_size: ${net.heightmap_size}
    heightmap_resolution: ${div:0.448,${net.heightmap_size}}  # 0.448 m workspace
    camera: orthographic
    motion: kinematic
    num_objects: 10
    object_size: 0.05
  real:                   # RealUR5Env kwargs: simulated hardware with a reality gap by default;
    _target_: csar_torchrl.envs.real.RealUR5Env   # a robot cell: RealUR5Env.from_robot (README)
    _convert_: all
    heightmap_size: ${net.heightmap_size}
    heightmap_resolution: ${div:0.448,${net.heightmap_size}}
    camera_resolution: [320, 180]
    reality_gap: 1.0
    num_objects: 10

net:
  _target_: csar_torchrl.modules.SuctionNet
  variant: lite
  heightmap_size: 64

agent:                    # PixelDQNAgent kwargs (device comes from `device`)
  gamma: 0.5
  lr: 1.0e-3
  optimizer: sgd
  momentum: 0.9
  eps_init: 0.5
  eps_end: 0.1
  annealing_num_steps: 100
  target_update: hard
  target_update_interval: 10
  replay_capacity: 300
  batch_size: 8
  prioritized: true
  reward_scale: 5.0e-4
  precision: auto         # fp32 | bf16 | auto: bf16 where native (docs/performance.md)

real_agent: {}            # agent overrides for the real robot's agent alone, e.g.
                          # {explore_local_fraction: 0.0} (the sim agents keep `agent`)

consensus:
  topology: star          # star (centre: real_rank) | complete | ring | line | empty
  weights: metropolis
  center_self_weight: null  # star: the centre's own weight in W (null: Metropolis, 1/M)
  order: cta              # cta (paper) | atc
  include_buffers: true   # also mix BatchNorm running statistics
  every: 1
  steps: 1                # consensus iterations per mix (W ** steps)

pretrain:                 # sim-only pre-training, cached (shared with recipes/csar.py)
  level: 0.5              # null: every agent starts from scratch
  levels: [0.3, 0.5, 0.7, 0.9]
  max_steps: 1500
  seed: 0
  agent:
    replay_capacity: 1500
  env_sim: {}             # env.sim overrides during pre-training
  cache_dir: runs/pretrained

metrics:
  window: 20
  threshold: 0.8
  disagreement_every: 10  # log ||psi - mean psi|| every k steps (one all_reduce); 0: never

checkpoint:
  every: 50               # every rank checkpoints (and resets its env) at the same steps
  keep: 2                 # >= 2 (ranks may be one checkpoint apart after a crash)
  env_resync: rebuild     # rebuild | reseed | never (physical robot)

logger:
  backend: csv            # csv | tensorboard | wandb | none (each rank: <run>/rank<r>/logs)
  exp_name: csv

callbacks: []             # extra runner ops per rank, hydra nodes instantiated with rank, attempt
                          # and log: [{_target_: my.module.MyOp, ...}] (training/runner.py); the
                          # tests inject faults this way (tests/recipes/faults.py)
log_every: 10             # a progress line per rank every k steps (stderr + rank<r>/train.log)
runs_root: runs
run_dir: null             # null: runs/csar_distributed/<timestamp> (chosen by rank 0)
resume: false             # torchrun restarts (TORCHELASTIC_RESTART_COUNT > 0) always resume

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false

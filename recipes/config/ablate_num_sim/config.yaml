# Study over the csar recipe (recipes/config/csar): every variant x seed is one csar run.
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

seeds: [0, 1, 2]
num_sims: [1, 2, 3, 5, 7]   # sim agents (+ 1 real); the paper: 1, 2, 3
csar_preset: default      # preset of recipes/config/csar every run starts from
csar_overrides: []        # e.g. ["total_steps=200", "agent.lr=1e-3"]
out_dir: runs/ablate_num_sim

hydra:
  run:
    dir: .
  output_subdir: null

# Study over the csar recipe (recipes/config/csar): every variant x seed is one csar run.
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

seeds: [0, 1, 2]
levels: [0.3, 0.5, 0.7, 0.9]  # sim success pre-trained to
csar_preset: default      # preset of recipes/config/csar every run starts from
csar_overrides: []        # e.g. ["total_steps=200", "agent.lr=1e-3"]
out_dir: runs/ablate_pretrain

hydra:
  run:
    dir: .
  output_subdir: null

# Diagnostics of learned and baseline policies on held-out scenes (csar_torchrl/experiments/diagnostics.py).
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

diagnostic: start         # start | bottleneck | kinds | failures | reset
csar_preset: reference    # the csar config whose cells (and start) are diagnosed ...
csar_overrides: []        # ... with these csar overrides, e.g. ["pretrain.level=0.7"]
runs: []                  # finished csar run folders (kinds: their agents; failures: each run)
robots_of_run: [real, sim0]   # kinds: whose frozen agents of each run
with_start: false         # kinds: also the pre-trained start of the csar config
cells: [sim, real]        # env kinds (failures: the real cells only)
object_sets: [cubes, cylinders, novel]   # kinds: the first only
num_scenes: 20            # held-out scenes per cell (kinds: 12 is what the docs' table used) ...
picks_per_scene: 5        # ... x picks = 100 picks per cell
strides: [2, 4]           # bottleneck: the Q-map strides the heuristic is pooled through
num_threads: 1
out_dir: runs/diagnose    # <out_dir>/<diagnostic>.json

hydra:
  run:
    dir: .
  output_subdir: null

# Greedy evaluation of a trained real agent on other object sets.
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

train_run: null           # a finished csar run folder (holds final.pt); null: train one now
object_sets: [cubes, cylinders, novel]   # novel = irregular compound shapes
object_set_key: object_set               # env kwarg that selects the object set
eval_env: auto            # real | sim | auto (real if its env takes object_set, else sim)
num_picks: 100            # greedy picks per object set and seed
seeds: [0, 1, 2]          # evaluation scene seeds
num_threads: 1
csar_preset: default      # used when train_run is null
csar_overrides: []
out_dir: runs/novel_objects

hydra:
  run:
    dir: .
  output_subdir: null

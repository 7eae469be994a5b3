# Frozen greedy evaluation of a trained policy and the baselines on held-out scenes.
defaults:
  - _self_
  - preset: default
  - override hydra/job_logging: stdout

run_dir: null             # a run folder (config.yaml + final.pt); null: baselines only
robot: real               # whose agent: real | sim0 | ...
step: null                # null: final.pt; else checkpoints/step_<step>/ (if still kept)
averaged: null            # null: the averaged network where the run kept one; false: last weights
d4_average: false         # average the Q-map over the heightmap's 8 flips / quarter turns
avoid_failed_radius: 0    # failure memory at deployment, cells (0: plain greedy; 0.5: the failed pixel alone)
seal_rim_radius: null     # metres: the net's best cell among those where a cup rim this size
                          # (+ seal_margin) has room on a flat top (SealFilter; e.g. 0.013 for
                          # the real cell's cup); cell: each simulated cell's own cup; null: off
seal_margin: 0.0035       # room beyond the rim (metres; chosen on seed_stream 1, docs/results.md)
cells: [sim, real]        # env kinds: the run's env.sim / env.real
porous_fraction: null     # null: the cells' own; a number: that share of every cell's objects
                          # porous (pale, never seal; docs/environment.md), e.g. 0.3
object_sets: [cubes, cylinders, novel]
baselines: [random, heuristic, oracle]
num_scenes: 20            # held-out scenes per cell ...
picks_per_scene: 5        # ... x picks = 100 picks per cell
seed_stream: 0            # held-out stream (seeds 2**31 + stream * 10**6 + k)
csar_preset: default      # cells of the csar config when run_dir is null ...
csar_overrides: []        # ... with these csar overrides, e.g. ["env.real.reality_gap=2"]
num_threads: 1
out_dir: null             # null: <run_dir>/eval, or runs/evaluate_policy

hydra:
  run:
    dir: .
  output_subdir: null

# @package _global_
# Cells with porous objects (foam, open-cell sponge: pale, and no cup seals on them; the same
# shapes in depth): a share of every scene's objects, in the sims (their pre-training too) and
# in the simulated real cell. Where a depth-only heuristic cannot tell what seals and a Q-map
# that reads colour can (docs/results.md, "Porous objects").
#   python recipes/csar.py +cell=porous
#   python recipes/evaluate_policy.py run_dir=<run>          # its cells keep the fraction
env:
  sim:
    porous_fraction: 0.3  # 3 of 10 objects
  real:
    porous_fraction: 0.2  # 1 of 6: five sealable objects for five picks a held-out scene

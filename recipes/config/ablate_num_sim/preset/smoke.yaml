# @package _global_
# Smoke: one seed, two variants, the csar smoke preset (32x32, a dozen steps); < 1 min on CPU.
seeds: [0]
num_sims: [1, 2]
csar_preset: smoke

# @package _global_
# Smoke: one seed, two variants, the csar smoke preset (32x32, a dozen steps); < 1 min on CPU.
seeds: [0]
levels: [0.2, 0.3]
csar_preset: smoke

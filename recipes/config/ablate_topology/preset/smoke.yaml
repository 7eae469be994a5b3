# @package _global_
# Smoke: one seed, two variants, the csar smoke preset (32x32, a dozen steps); < 1 min on CPU.
seeds: [0]
topologies: [star, ring]
orders: [cta]
csar_preset: smoke

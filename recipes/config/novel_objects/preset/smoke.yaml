# @package _global_
# Smoke: train the csar smoke run, 10 greedy picks per object set, one seed; < 1 min on CPU.
num_picks: 10
seeds: [0]
csar_preset: smoke

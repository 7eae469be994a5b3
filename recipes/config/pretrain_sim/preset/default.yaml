# @package _global_
# The default CPU configuration (the one benchmarks/bench_learning.py measures): SimUR5Env 32x32
# heightmaps at 0.014 m/px, 10 cubes of 5 cm, kinematic motion; lite SuctionNet (stride 2);
# the paper's optimiser (SGD lr 1e-4, momentum 0.9), Huber loss on unscaled rewards, gamma 0.5,
# 1 newest + 16 replayed transitions per step, epsilon 0.5 -> 0.1 over 150 steps.
# All values live in config.yaml; this file only names the preset.

# @package _global_
# The paper's scale (Liu et al., ICRA 2023): 224x224 heightmaps at 2 mm/px over the same 0.448 m
# workspace, SuctionNet("paper") (2x ResNet-18 on the 2x-zoomed maps), a 640x480 pinhole camera
# and physics motion in sim, the Kinect's 1280x720 on the real cell, SGD lr 1e-4 and epsilon
# 0.5 -> 0.1 over the 270 real steps. About 6 s per agent step on this 2-core CPU
# (docs/agent.md): hours per seed; meant for a GPU or an AMX CPU (docs/performance.md).
#   python recipes/csar.py preset=paper seed=0
# The protocol is preset=lite_paper's (cubes only, frozen pre-training level, the frozen curve
# from step 0 every 15 real steps, 2 porous cubes in the real cell); only the scale differs.
defaults:
  - lite_paper
  - _self_
net:
  variant: paper
  heightmap_size: 224
env:
  sim:
    camera: pinhole
    motion: physics
  real:
    camera_resolution: [1280, 720]
agent:
  lr: 1.0e-4
  explore_local_fraction: 0.0   # the paper's uniform epsilon picks
  annealing_num_steps: 270
pretrain:
  max_steps: 3000

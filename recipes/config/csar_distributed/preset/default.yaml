# @package _global_
# Default: lite net on 64x64 heightmaps, pre-trained to 0.5; M = torchrun's --nproc-per-node.

# @package _global_
# Default: 3 sim + 1 real on 64x64 heightmaps with the lite net (the `make demo` size).

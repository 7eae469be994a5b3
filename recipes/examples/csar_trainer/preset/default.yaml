# @package _global_
# The full run (the values in config.yaml); nothing to override.

# @package _global_
# The full CartPole run (the values in config.yaml); nothing to override.

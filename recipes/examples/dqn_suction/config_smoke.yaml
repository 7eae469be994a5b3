# `--config-name config_smoke` is `preset=smoke` (preset/smoke.yaml), kept for old commands.
defaults:
  - config
  - override preset: smoke
  - _self_

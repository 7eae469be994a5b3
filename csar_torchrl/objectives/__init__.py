"""Pixel-wise DQN loss set-up (TorchRL DQNLoss) and target-network updaters."""

from csar_torchrl.objectives.dqn import (
    DenseRewardDQNLoss,
    HardTargetUpdate,
    SoftTargetUpdate,
    TargetBufferSyncWarning,
    make_dqn_loss,
    make_target_updater,
)

__all__ = [
    "make_dqn_loss",
    "DenseRewardDQNLoss",
    "HardTargetUpdate",
    "SoftTargetUpdate",
    "make_target_updater",
    "TargetBufferSyncWarning",
]

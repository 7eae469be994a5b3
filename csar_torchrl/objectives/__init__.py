"""Pixel-wise DQN loss set-up (TorchRL DQNLoss) and target-network updaters."""

from csar_torchrl.objectives.dqn import (
    DenseRewardDQNLoss,
    HardTargetUpdate,
    SoftTargetUpdate,
    make_dqn_loss,
    make_target_updater,
    tie_loss_buffers,
)

__all__ = [
    "make_dqn_loss",
    "DenseRewardDQNLoss",
    "tie_loss_buffers",
    "HardTargetUpdate",
    "SoftTargetUpdate",
    "make_target_updater",
]

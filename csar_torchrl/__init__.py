"""csar_torchrl: consensus-based sim-and-real deep RL (CSAR) for UR5 suction, built on TorchRL.

Sub-packages, upstream to downstream:

- :mod:`csar_torchrl.envs`: suction pick-and-place environments (PyBullet sim, real UR5).
- :mod:`csar_torchrl.modules`: the suction Q-network and its actors.
- :mod:`csar_torchrl.objectives`: the pixel-wise DQN loss set-up.
- :mod:`csar_torchrl.data`: replay buffers.
- :mod:`csar_torchrl.consensus`: topologies, Laplacian mixing, hooks, torch.distributed mixing.
- :mod:`csar_torchrl.training`: the CSAR loop over M agents, strategies, metrics, checkpoints.
"""

__version__ = "0.1.0"

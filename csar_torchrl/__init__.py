"""csar_torchrl: consensus-based sim-and-real deep RL (CSAR) for UR5 suction, built on TorchRL.

Sub-packages, upstream to downstream:

- :mod:`csar_torchrl.envs`: suction pick-and-place environments (PyBullet sim, real UR5).
- :mod:`csar_torchrl.modules`: the suction Q-network and its actors.
- :mod:`csar_torchrl.objectives`: the pixel-wise DQN loss set-up.
- :mod:`csar_torchrl.data`: replay buffers.
- :mod:`csar_torchrl.consensus`: topologies, Laplacian mixing, hooks, torch.distributed mixing.
- :mod:`csar_torchrl.training`: the agent, the CSAR loop over M agents, the runner, strategies,
  metrics, agent checkpoints, frozen evaluation (the library ends here).
- :mod:`csar_torchrl.experiments`: the application on top: recipe configs, run folders, run
  checkpoints, studies, plots, the distributed rank. No library package imports it.

``import csar_torchrl`` registers the Gymnasium id :data:`GYM_ID`
(``"csar_torchrl/SuctionPick-v0"``, the simulated suction task) without importing the simulator:
the entry point is a string, so PyBullet loads only when an env is made. Gymnasium 1.x has no
plugin loading (the ``gymnasium.envs`` entry-point group was read up to 0.29 only), so a process
that does not import this package does not know the id. Processes started with ``spawn``
(TorchRL's default, and so the workers of ``GymEnv(GYM_ID, num_envs=2)``) re-import the main
script, and with it this package; anywhere else (a notebook, ``python -c``, a tool that only
takes an id) use the id ``"csar_torchrl:csar_torchrl/SuctionPick-v0"``, which makes Gymnasium
import the package itself in every process.

Examples:
    >>> import gymnasium as gym
    >>> import csar_torchrl
    >>> csar_torchrl.GYM_ID in gym.registry
    True
"""

import gymnasium

__version__ = "0.1.0"

#: The Gymnasium id of the simulated suction task (``gymnasium.make(GYM_ID, **SimUR5Env kwargs)``).
GYM_ID = "csar_torchrl/SuctionPick-v0"


def _register_gym() -> None:
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ID, entry_point="csar_torchrl.envs.gym_env:SuctionPickGymEnv")


_register_gym()

"""Suction pick-and-place environments for CSAR.

- :class:`SimUR5Env`: the simulated UR5 (PyBullet), a TorchRL ``EnvBase``.
- :class:`SuctionPickEnv` + :class:`SuctionBackend`: the shared env over any backend (the real
  robot builds :class:`RealUR5Env` on it in :mod:`csar_torchrl.envs.real`).
- :mod:`~csar_torchrl.envs.heightmap`, :mod:`~csar_torchrl.envs.camera`,
  :mod:`~csar_torchrl.envs.rewards`, :mod:`~csar_torchrl.envs.objects`.

The Gymnasium id ``csar_torchrl/SuctionPick-v0`` (:data:`csar_torchrl.GYM_ID`) is registered by
``import csar_torchrl`` itself.
"""

from csar_torchrl import GYM_ID
from csar_torchrl.envs.camera import CameraIntrinsics, CameraPose, PinholeCamera
from csar_torchrl.envs.heightmap import Workspace, project_to_heightmap
from csar_torchrl.envs.rewards import BinaryReward, GradedReward, make_reward
from csar_torchrl.envs.sim.env import SimUR5Env
from csar_torchrl.envs.suction_env import Heightmaps, PickOutcome, SuctionBackend, SuctionPickEnv

__all__ = [
    "BinaryReward",
    "CameraIntrinsics",
    "CameraPose",
    "GYM_ID",
    "GradedReward",
    "Heightmaps",
    "PickOutcome",
    "PinholeCamera",
    "SimUR5Env",
    "SuctionBackend",
    "SuctionPickEnv",
    "Workspace",
    "make_reward",
    "project_to_heightmap",
    "RealUR5Env",
]


def __getattr__(name: str):
    # RealUR5Env lives in envs.real (drivers, safety, calibration); imported on first use so that
    # `import csar_torchrl.envs` stays light and free of import cycles.
    if name == "RealUR5Env":
        from csar_torchrl.envs.real import RealUR5Env

        return RealUR5Env
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

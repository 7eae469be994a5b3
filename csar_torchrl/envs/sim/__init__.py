"""The simulated UR5 suction robot: :class:`SimUR5Env` (:mod:`~csar_torchrl.envs.sim.env`) over
its PyBullet world: scene, UR5 model, seal check, backend, ground truth."""

from csar_torchrl.envs.sim.backend import CAMERA_MODES, PyBulletBackend
from csar_torchrl.envs.sim.env import SimUR5Env
from csar_torchrl.envs.sim.ground_truth import GroundTruth
from csar_torchrl.envs.sim.robot import MOTION_MODES, UR5
from csar_torchrl.envs.sim.suction import SealCheck, SealResult
from csar_torchrl.envs.sim.world import PyBulletWorld

__all__ = [
    "CAMERA_MODES",
    "GroundTruth",
    "MOTION_MODES",
    "PyBulletBackend",
    "PyBulletWorld",
    "SealCheck",
    "SealResult",
    "SimUR5Env",
    "UR5",
]

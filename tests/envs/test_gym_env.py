"""The Gymnasium id and TorchRL's GymEnv over it: registration on ``import csar_torchrl`` (and by
Gymnasium itself with the ``"csar_torchrl:"`` id prefix), NumPy ``info`` values (``NO_DISTANCE``
= -1 for "no distance"), Gymnasium's ``check_env``, ``make_vec`` info dtypes, ``GymEnv(...,
num_envs=2)`` with spawned workers."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs import GymEnv

import csar_torchrl
from csar_torchrl.envs.gym_env import NO_DISTANCE

from .sim.sim_configs import SMALL

GYM_ID = "csar_torchrl/SuctionPick-v0"
TINY = dict(SMALL, heightmap_size=32, heightmap_resolution=0.014, num_objects=4)

_VECTOR_SCRIPT = textwrap.dedent(
    """
    import os
    import sys

    import gymnasium as gym

    import csar_torchrl  # alone: registers the id (and spawned workers re-import this script)

    if __name__ == "__main__":
        assert "csar_torchrl/SuctionPick-v0" in gym.registry, "not registered by the import"
        assert "pybullet" not in sys.modules, "registration imported the simulator"
        import torch
        from torchrl.envs import GymEnv

        torch.set_num_threads(1)
        env = GymEnv("csar_torchrl/SuctionPick-v0", num_envs=2, categorical_action_encoding=True,
                     heightmap_size=16, heightmap_resolution=0.028, camera="orthographic",
                     motion="kinematic", num_objects=3)
        td = env.rollout(2, break_when_any_done=False)
        env.close()
        nxt = td["next"]
        print("FILE", os.path.realpath(csar_torchrl.__file__))
        print("SHAPES", tuple(td["action"].shape), tuple(nxt["color_heightmap"].shape),
              nxt["color_heightmap"].dtype, tuple(nxt["distance"].shape), nxt["distance"].dtype,
              nxt["suction_success"].dtype, nxt["object_count"].dtype)
        missed = ~nxt["suction_success"]
        print("NO_DISTANCE_WHEN_MISSED", bool((nxt["distance"][missed] == -1.0).all()))
    """
)


def _this_checkout_env() -> dict[str, str]:
    """The environment for a subprocess that imports the ``csar_torchrl`` this test imported
    (after ``pip install -e .`` that is the installed one; here, maybe a worktree)."""
    root = Path(csar_torchrl.__file__).resolve().parents[1]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(root), *filter(None, [os.environ.get("PYTHONPATH")])]))


def test_import_csar_torchrl_registers_id_and_gymenv_num_envs_2(tmp_path):
    script = tmp_path / "vector_gym.py"
    script.write_text(_VECTOR_SCRIPT)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=400, cwd=tmp_path, env=_this_checkout_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"FILE {os.path.realpath(csar_torchrl.__file__)}" in proc.stdout, proc.stdout
    assert ("SHAPES (2, 2) (2, 2, 3, 16, 16) torch.uint8 (2, 2) torch.float32 torch.bool "
            "torch.int64") in proc.stdout, proc.stdout
    assert "NO_DISTANCE_WHEN_MISSED True" in proc.stdout


_PLAIN_SCRIPT = textwrap.dedent(
    """
    import os
    import sys

    import gymnasium as gym
    import torch
    from torchrl.envs import GymEnv

    ID = "csar_torchrl:csar_torchrl/SuctionPick-v0"  # Gymnasium imports the package itself
    KW = dict(heightmap_size=16, heightmap_resolution=0.028, camera="orthographic",
              motion="kinematic", num_objects=3)
    assert "csar_torchrl" not in sys.modules
    torch.set_num_threads(1)
    env = gym.make(ID, **KW)
    obs, info = env.reset(seed=0)
    env.close()
    print("FILE", os.path.realpath(sys.modules["csar_torchrl"].__file__))
    print("MADE", obs["depth_heightmap"].shape, float(info["distance"]))
    env = GymEnv(ID, num_envs=2, categorical_action_encoding=True, **KW)  # workers: spawn
    td = env.rollout(2, break_when_any_done=False)
    env.close()
    print("VECTOR", tuple(td["next", "distance"].shape), td["next", "suction_success"].dtype)
    """
)


def test_plain_interpreter_makes_the_id_without_importing_the_package(tmp_path):
    # `python -c`: no main script for spawned workers to re-import, and nothing imports
    # csar_torchrl but Gymnasium (for the "csar_torchrl:" prefix of the id)
    proc = subprocess.run([sys.executable, "-c", _PLAIN_SCRIPT], capture_output=True, text=True,
                          timeout=400, cwd=tmp_path, env=_this_checkout_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"FILE {os.path.realpath(csar_torchrl.__file__)}" in proc.stdout, proc.stdout
    assert "MADE (1, 16, 16) -1.0" in proc.stdout, proc.stdout
    assert "VECTOR (2, 2) torch.bool" in proc.stdout, proc.stdout


def _centre_action(env):
    sim = env.unwrapped.env
    x, y, _ = sim.object_positions()[0]
    i, j = sim.workspace.world_to_pixel(x, y)
    return int(i) * sim.workspace.shape[1] + int(j)


def test_info_is_numpy_with_finite_no_distance():
    env = gym.make(GYM_ID, **TINY)
    try:
        _, info = env.reset(seed=0)
        assert set(info) == {"suction_success", "object_count", "distance"}
        success = info["suction_success"]
        assert isinstance(success, np.ndarray) and success.shape == () and success.dtype == bool
        assert not success
        assert isinstance(info["object_count"], np.int64) and info["object_count"] == 4
        assert isinstance(info["distance"], np.float32) and info["distance"] == NO_DISTANCE == -1
        *_, info = env.step(0)  # the workspace corner: no object, no seal
        assert not info["suction_success"] and info["distance"] == NO_DISTANCE
        _, reward, _, _, info = env.step(_centre_action(env))
        assert info["suction_success"] and reward > 0
        assert isinstance(info["distance"], np.float32) and 0.0 <= info["distance"] < 0.015
        assert info["object_count"] == 3
    finally:
        env.close()


def test_torchrl_gymenv_reads_the_info_dict():
    env = GymEnv(GYM_ID, categorical_action_encoding=True, **TINY)
    try:
        env.auto_register_info_dict()  # TorchRL's info reader: needs NumPy values, never None
        env.set_seed(0)
        td = env.rollout(3, break_when_any_done=False)
        assert td["action"].shape == (3,) and td["action"].dtype == torch.int64
        nxt = td["next"]
        assert nxt["distance"].dtype == torch.float32 and nxt["distance"].shape == (3,)
        assert nxt["object_count"].dtype == torch.int64
        missed = ~nxt["suction_success"]
        assert (nxt["distance"][missed] == NO_DISTANCE).all()
        assert nxt["suction_success"].dtype == torch.bool
    finally:
        env.close()


def test_gymnasium_check_env_passes_on_the_registered_env():
    env = gym.make(GYM_ID, **TINY)
    try:
        check_env(env.unwrapped)  # its step-determinism check compares infos with ==
    finally:
        env.close()


def test_make_vec_infos_have_bool_int_float_dtypes():
    envs = gym.make_vec(GYM_ID, num_envs=2, vectorization_mode="sync", **TINY)
    try:
        _, info = envs.reset(seed=0)
        *_, stepped = envs.step(np.array([0, 1]))
        for infos in (info, stepped):
            dtypes = {k: infos[k].dtype for k in ("suction_success", "object_count", "distance")}
            assert dtypes == {"suction_success": np.dtype(bool), "object_count": np.int64,
                              "distance": np.float32}, dtypes
            assert infos["distance"].shape == (2,)
        assert not stepped["suction_success"].any() and (stepped["distance"] == -1).all()
    finally:
        envs.close()

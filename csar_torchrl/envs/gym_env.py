"""Gymnasium interface: ``gymnasium.make("csar_torchrl/SuctionPick-v0", **SimUR5Env kwargs)``.

Observation: ``Dict(color_heightmap=Box(0, 255, (3, H, W), uint8), depth_heightmap=Box(0,
max_height, (1, H, W), float32))``; action: ``Discrete(H * W)`` (row-major pixel ``i * W + j``).

``info`` (after ``reset`` and after every ``step``, always the same keys and NumPy types, so that
Gymnasium's vector envs stack them and TorchRL's ``GymEnv`` reads them into its TensorDict):

- ``"suction_success"``: a 0-d ``bool`` array (``False`` after ``reset``; an ``np.bool_`` would
  come back from ``gymnasium.make_vec`` as a ``dtype=object`` array, a Python ``bool`` would break
  TorchRL's info reader);
- ``"object_count"``: ``np.int64``, objects left in the workspace;
- ``"distance"``: ``np.float32``, xy distance (m) from the suction point to the picked object's
  centre, :data:`NO_DISTANCE` (``-1.0``) when there is none (after ``reset``, a failed pick).
  Filter with ``distance >= 0``. Not NaN: Gymnasium's ``check_env`` compares infos with ``==``.

Why this is a hand-written wrapper and not TorchRL's ``EnvBase.register_gym`` (checked with
torchrl 0.14.1 and gymnasium 1.4): that wrapper returns ``reward``/``terminated``/``truncated`` as
shape-``[1]`` arrays (Gymnasium's checker warns that they must be a float and booleans), its
``reset`` does not seed ``np_random`` (``gymnasium.utils.env_checker.check_env`` fails), the
uint8 colour heightmap comes back through ``GymEnv`` as float32 (4x the memory), and it can only
put TensorDict entries into ``info`` (the pick distance is not one).

With TorchRL, ``GymEnv("csar_torchrl/SuctionPick-v0", categorical_action_encoding=True, ...)``
keeps the action a pixel index (the default one-hot action is ``H * W`` int64 per step), and
``num_envs=N`` runs N copies in Gymnasium's ``AsyncVectorEnv``. Where nothing imports
``csar_torchrl`` (``python -c``, a notebook: spawned workers then miss the id), pass the id as
``"csar_torchrl:csar_torchrl/SuctionPick-v0"`` and Gymnasium imports the package.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDictBase

from csar_torchrl import GYM_ID
from csar_torchrl.envs.sim.env import SimUR5Env
from csar_torchrl.envs.suction_env import PickOutcome

__all__ = ["NO_DISTANCE", "SuctionPickGymEnv", "GYM_ID"]

#: ``info["distance"]`` when a step has no pick distance (after ``reset``, a failed pick): finite,
#: so that infos compare equal under the same seed and actions, and never a real distance.
NO_DISTANCE: float = -1.0


def _info(td: TensorDictBase, outcome: PickOutcome | None) -> dict[str, np.generic | np.ndarray]:
    no_distance = outcome is None or outcome.distance is None
    distance = NO_DISTANCE if no_distance else outcome.distance
    return {
        "suction_success": np.array(bool(td["suction_success"])),
        "object_count": np.int64(int(td["object_count"])),
        "distance": np.float32(distance),
    }


class SuctionPickGymEnv(gym.Env):
    """The simulated suction task as a :class:`gymnasium.Env` (wraps :class:`SimUR5Env`).

    Keyword Args:
        render_mode: ``None`` or ``"rgb_array"`` (the colour heightmap, ``[H, W, 3]``).
        **kwargs: any :class:`~csar_torchrl.envs.SimUR5Env` keyword argument.

    Examples:
        >>> import gymnasium as gym
        >>> import csar_torchrl  # registers the id
        >>> env = gym.make("csar_torchrl/SuctionPick-v0", heightmap_size=32,
        ...                heightmap_resolution=0.014, camera="orthographic", motion="kinematic")
        >>> obs, info = env.reset(seed=0)
        >>> obs["depth_heightmap"].shape, int(env.action_space.n)
        ((1, 32, 32), 1024)
        >>> info["distance"].dtype, float(info["distance"]) == NO_DISTANCE
        (dtype('float32'), True)
        >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, *, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Unknown render_mode {render_mode!r}; use None or 'rgb_array'.")
        self.render_mode = render_mode
        self.env = SimUR5Env(**kwargs)
        h, w = self.env.heightmap_shape
        self.observation_space = spaces.Dict(
            {
                "color_heightmap": spaces.Box(0, 255, (3, h, w), np.uint8),
                "depth_heightmap": spaces.Box(
                    0.0, float(self.env.workspace.max_height), (1, h, w), np.float32
                ),
            }
        )
        self.action_space = spaces.Discrete(h * w)
        self._td: TensorDictBase | None = None

    @staticmethod
    def _obs(td: TensorDictBase) -> dict[str, np.ndarray]:
        return {
            "color_heightmap": td["color_heightmap"].cpu().numpy(),
            "depth_heightmap": td["depth_heightmap"].cpu().numpy(),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(int(seed))
        self._td = self.env.reset()
        return self._obs(self._td), _info(self._td, None)

    def step(self, action):
        """One pick at the row-major pixel ``action``; Gymnasium's five-tuple.

        Returns:
            ``(observation, reward, terminated, truncated, info)``; ``info`` holds NumPy values
            (``distance`` is :data:`NO_DISTANCE` when the pick had no distance).
        """
        if self._td is None:
            raise RuntimeError("Call reset() before step().")
        if not self.action_space.contains(action):
            raise ValueError(
                f"Action {action!r} is not in Discrete({self.action_space.n}); pass the "
                "row-major pixel index i * W + j (with TorchRL's GymEnv, pass "
                "categorical_action_encoding=True to get pixel indices, not one-hot vectors)."
            )
        td = self._td.clone(False)
        td["action"] = torch.tensor(int(action), dtype=torch.int64)
        nxt = self.env.step(td)["next"]
        self._td = nxt
        return (
            self._obs(nxt), float(nxt["reward"]), bool(nxt["terminated"]),
            bool(nxt["truncated"]), _info(nxt, self.env.last_outcome),
        )

    def render(self):
        if self.render_mode == "rgb_array" and self._td is not None:
            return self._td["color_heightmap"].permute(1, 2, 0).cpu().numpy()
        return None

    def close(self) -> None:
        if not self.env.is_closed:
            self.env.close()

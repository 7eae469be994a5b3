"""A fake :class:`~csar_torchrl.envs.SuctionBackend` for fast tests, under the real env.

:class:`FakeCubeBackend` replaces the physics by a rule: ``num_objects`` square "cubes" of
``cube_px`` pixels (5 cm high) lie on a small heightmap (uniform random corners, overlaps
allowed); a pick succeeds when its pixel lies on a cube, and that cube (the one whose centre is
nearest the pick when cubes overlap) leaves the workspace. With ``success_rate`` a pick succeeds
with that fixed probability instead, wherever it lands (taking the cube under the pixel, or the
nearest one). The backend reports the xy distance to the picked cube's centre, so the env's
graded reward works as in sim.

:func:`fake_suction_env` wraps it in the production
:class:`~csar_torchrl.envs.SuctionPickEnv`: the specs, keys, action checks, rewards, episode
rules and seeding under test are the real env's. :func:`fake_sim_env` and :func:`fake_real_env`
stand in for ``SimUR5Env`` (graded reward) and ``RealUR5Env`` (binary reward) as hydra
``env._target_``; they accept and ignore the other keyword arguments of those envs (camera,
motion, reality gap, ...).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.suction_env import Heightmaps, PickOutcome, SuctionBackend, SuctionPickEnv

__all__ = ["FakeCubeBackend", "fake_real_env", "fake_sim_env", "fake_suction_env"]

CUBE_HEIGHT = 0.05
TABLE_RGB = (90, 90, 90)
CUBE_RGB = (200, 40, 40)
#: metres per pixel: the graded reward's 5/10/15 mm bands are then the centre pixel (2000), one
#: pixel off (1000) and two pixels off along an axis (100)
DEFAULT_RESOLUTION = 0.007
DEFAULT_CENTER = (0.45, 0.0)


class FakeCubeBackend(SuctionBackend):
    """Square cubes on a heightmap; a pick on a cube removes it (see the module docstring).

    Keyword Args:
        heightmap_size: heightmap side ``H = W`` in pixels.
        heightmap_resolution: metres per pixel (distances for the graded reward).
        num_objects: cubes per scene.
        cube_px: cube side in pixels.
        success_rate: ``None``: the cube rule; else a pick succeeds with this probability.
        seed: initial seed of the layout generator.
    """

    def __init__(self, *, heightmap_size: int = 16,
                 heightmap_resolution: float = DEFAULT_RESOLUTION, num_objects: int = 3,
                 cube_px: int = 3, success_rate: float | None = None, seed: int = 0) -> None:
        if not 1 <= int(cube_px) <= int(heightmap_size):
            raise ValueError(f"cube_px must be in [1, heightmap_size], got {cube_px}.")
        self.workspace = Workspace.from_heightmap_size(
            DEFAULT_CENTER, heightmap_size=int(heightmap_size), resolution=heightmap_resolution)
        self.num_objects, self.cube_px = int(num_objects), int(cube_px)
        self.success_rate = success_rate
        self.cubes: list[tuple[int, int]] = []  # top-left corners (i, j)
        self.rng = np.random.default_rng(int(seed))

    # ------------------------------------------------------------------ geometry
    def centre_pixel(self, k: int) -> tuple[int, int]:
        """The pixel at (or, for an even ``cube_px``, next to) the centre of cube ``k``."""
        i, j = self.cubes[k]
        return i + self.cube_px // 2, j + self.cube_px // 2

    def on_cube(self) -> np.ndarray:
        """bool ``[H, W]``: the pixels a pick would succeed on now (the cube rule)."""
        h, w = self.workspace.shape
        mask = np.zeros((h, w), dtype=bool)
        for i, j in self.cubes:
            mask[i:i + self.cube_px, j:j + self.cube_px] = True
        return mask

    def _centre_world(self, k: int) -> np.ndarray:
        i, j = self.cubes[k]
        half = (self.cube_px - 1) / 2
        return self.workspace.pixel_to_world(i + half, j + half)[:2]

    # ------------------------------------------------------------------ SuctionBackend
    def reset_scene(self) -> None:
        hi = self.workspace.shape[0] - self.cube_px
        corners = self.rng.integers(0, hi + 1, size=(self.num_objects, 2))
        self.cubes = [(int(i), int(j)) for i, j in corners]

    def observe(self) -> Heightmaps:
        h, w = self.workspace.shape
        color = np.empty((3, h, w), dtype=np.uint8)
        color[:] = np.asarray(TABLE_RGB, dtype=np.uint8)[:, None, None]
        depth = np.zeros((1, h, w), dtype=np.float32)
        c = self.cube_px
        for i, j in self.cubes:
            color[:, i:i + c, j:j + c] = np.asarray(CUBE_RGB, dtype=np.uint8)[:, None, None]
            depth[:, i:i + c, j:j + c] = CUBE_HEIGHT
        return Heightmaps(color=color, depth=depth)

    def pick(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        i, j = pixel
        c = self.cube_px
        under = [k for k, (a, b) in enumerate(self.cubes) if a <= i < a + c and b <= j < b + c]
        if self.success_rate is None:
            success = bool(under)
        else:
            success = bool(self.cubes) and bool(self.rng.random() < self.success_rate)
        if not success:
            return PickOutcome(success=False)
        dist = {k: float(np.linalg.norm(self._centre_world(k) - position[:2]))
                for k in (under or range(len(self.cubes)))}
        k = min(dist, key=dist.get)
        del self.cubes[k]
        return PickOutcome(success=True, distance=dist[k], object_id=k)

    def object_count(self) -> int:
        return len(self.cubes)

    def seed(self, seed: int) -> None:
        self.rng = np.random.default_rng(int(seed))


def fake_suction_env(heightmap_size: int = 16, *, heightmap_resolution: float = DEFAULT_RESOLUTION,
                     num_objects: int = 3, cube_px: int = 3, success_rate: float | None = None,
                     seed: int = 0, backend: type[FakeCubeBackend] = FakeCubeBackend,
                     **env_kwargs: Any) -> SuctionPickEnv:
    """The production :class:`SuctionPickEnv` over a :class:`FakeCubeBackend`.

    Args:
        heightmap_size: heightmap side in pixels.

    Keyword Args:
        heightmap_resolution, num_objects, cube_px, success_rate, seed: the backend's.
        backend: the backend class (a subclass of :class:`FakeCubeBackend`).
        **env_kwargs: :class:`SuctionPickEnv` keyword arguments (``reward``, ``max_steps``,
            ``max_consecutive_failures``, ``action_mask``, ...).
    """
    return SuctionPickEnv(
        backend(heightmap_size=heightmap_size, heightmap_resolution=heightmap_resolution,
                num_objects=num_objects, cube_px=cube_px, success_rate=success_rate, seed=seed),
        **env_kwargs)


_ENV_KWARGS = ("reward", "max_steps", "max_consecutive_failures", "empty_threshold",
               "action_mask", "device")


def _stand_in(reward: str, heightmap_size: int, kwargs: dict[str, Any]) -> SuctionPickEnv:
    keep = {k: kwargs[k] for k in ("heightmap_resolution", "num_objects", "cube_px",
                                   "success_rate", "seed", *_ENV_KWARGS) if k in kwargs}
    keep.setdefault("reward", reward)
    return fake_suction_env(heightmap_size, **keep)


def fake_sim_env(heightmap_size: int = 16, **kwargs: Any) -> SuctionPickEnv:
    """Stand-in for ``SimUR5Env`` (graded reward): its other keyword arguments are ignored."""
    return _stand_in("graded", heightmap_size, kwargs)


def fake_real_env(heightmap_size: int = 16, **kwargs: Any) -> SuctionPickEnv:
    """Stand-in for ``RealUR5Env`` (binary reward): its other keyword arguments are ignored."""
    return _stand_in("binary", heightmap_size, kwargs)

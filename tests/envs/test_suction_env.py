"""The shared SuctionPickEnv over a minimal in-memory backend: keys, specs, episode logic.

The backend here is a deliberately tiny world (objects are cells of a grid that disappear when
picked) so that the episode rules can be checked exactly; the PyBullet backend is tested in
tests/envs/sim.
"""

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.suction_env import Heightmaps, PickOutcome, SuctionBackend, SuctionPickEnv


class GridBackend(SuctionBackend):
    """Objects are 1-cell bumps; a pick on a bump removes it."""

    def __init__(self, n=3, stop_on_pick=None):
        self.workspace = Workspace.centered((0.0, 0.0), size=0.08, resolution=0.01)
        self.n = n
        self.stop_on_pick = stop_on_pick
        self.rng = np.random.default_rng(0)
        self.cells: set[tuple[int, int]] = set()
        self.picks = 0
        self.closed = False
        self.positions = []

    def reset_scene(self):
        h, w = self.workspace.shape
        idx = self.rng.choice(h * w, self.n, replace=False)
        self.cells = {divmod(int(k), w) for k in idx}
        self.picks = 0

    def observe(self):
        h, w = self.workspace.shape
        d = np.zeros((1, h, w), np.float32)
        for i, j in self.cells:
            d[0, i, j] = 0.05
        return Heightmaps(np.zeros((3, h, w), np.uint8), d)

    def pick(self, pixel, position):
        self.picks += 1
        self.positions.append(np.asarray(position))
        stop = self.stop_on_pick is not None and self.picks == self.stop_on_pick
        if tuple(pixel) in self.cells:
            self.cells.discard(tuple(pixel))
            return PickOutcome(True, distance=0.0, protective_stop=stop)
        return PickOutcome(False, protective_stop=stop)

    def object_count(self):
        return len(self.cells)

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def close(self):
        self.closed = True


def _act(env, td, pixel):
    td["action"] = torch.tensor(pixel[0] * env.workspace.shape[1] + pixel[1])
    return env.step(td)


def test_keys_specs_and_check_env_specs():
    env = SuctionPickEnv(GridBackend(), action_mask=True)
    check_env_specs(env)
    td = env.reset()
    assert td["color_heightmap"].shape == (3, 8, 8) and td["color_heightmap"].dtype == torch.uint8
    assert td["depth_heightmap"].dtype == torch.float32
    assert td["action_mask"].shape == (64,) and td["action_mask"].sum() == 3
    out = env.rand_step(td)["next"]
    for key, dtype in [("reward", torch.float32), ("done", torch.bool), ("terminated", torch.bool),
                       ("truncated", torch.bool), ("suction_success", torch.bool),
                       ("object_count", torch.int64)]:
        assert out[key].shape == (1,) and out[key].dtype == dtype, key
    env.close()
    assert env.backend.closed


def test_terminated_when_empty_and_pick_height_from_heightmap():
    backend = GridBackend(n=2)
    env = SuctionPickEnv(backend, reward="binary", max_steps=None, max_consecutive_failures=None)
    td = env.reset()
    cells = sorted(backend.cells)
    out = _act(env, td, cells[0])["next"]
    assert out["suction_success"].item() and out["reward"].item() == 2000.0
    assert not out["done"].item()
    np.testing.assert_allclose(backend.positions[-1][2], 0.05, atol=1e-6)
    out = _act(env, out, cells[1])["next"]
    assert out["terminated"].item() and out["done"].item() and not out["truncated"].item()
    assert out["object_count"].item() == 0


def test_truncated_by_failures_steps_and_protective_stop():
    backend = GridBackend(n=3)
    env = SuctionPickEnv(backend, max_steps=None, max_consecutive_failures=2)
    td = env.reset()
    empty = next((i, j) for i in range(8) for j in range(8) if (i, j) not in backend.cells)
    out = _act(env, td, empty)["next"]
    assert not out["done"].item() and out["reward"].item() == 0.0
    out = _act(env, out, empty)["next"]
    assert out["truncated"].item() and not out["terminated"].item() and out["done"].item()

    env = SuctionPickEnv(GridBackend(n=3), max_steps=1, max_consecutive_failures=None)
    out = _act(env, env.reset(), (0, 0))["next"]
    assert out["truncated"].item()

    env = SuctionPickEnv(GridBackend(n=3, stop_on_pick=1), max_steps=None)
    out = _act(env, env.reset(), (0, 0))["next"]
    assert out["truncated"].item()


def test_bad_actions_and_arguments():
    env = SuctionPickEnv(GridBackend())
    td = env.reset()
    td["action"] = torch.tensor(64)
    with pytest.raises(ValueError, match=r"outside \[0, 64\)"):
        env.step(td)
    td["action"] = torch.tensor(-1)
    with pytest.raises(ValueError, match="outside"):
        env.step(td)
    with pytest.raises(ValueError, match="max_steps"):
        SuctionPickEnv(GridBackend(), max_steps=0)
    with pytest.raises(ValueError, match="Unknown reward"):
        SuctionPickEnv(GridBackend(), reward="nope")
    with pytest.raises(ValueError, match="reward='binary'"):
        # the graded reward needs a distance; a backend that cannot measure it must say so
        class NoDistance(GridBackend):
            def pick(self, pixel, position):
                return PickOutcome(True, distance=None)

        e = SuctionPickEnv(NoDistance())
        e.rand_step(e.reset())

"""A tiny synthetic suction env with the env contract's keys, for fast loop-logic tests.

Square "cubes" of 5 cm height on a small heightmap; a suction succeeds when the chosen pixel lies
on a cube (that cube is then removed). It is a real TorchRL EnvBase (specs, seeding, resets), only
the physics is replaced by a rule, so CSAR-loop tests run in a fraction of a second per step.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class StandInSuctionEnv(EnvBase):
    def __init__(self, heightmap_size: int = 16, num_objects: int = 3, cube_px: int = 4,
                 max_steps: int = 12, success_rate: float | None = None, seed: int = 0,
                 **_sim_kwargs) -> None:
        # **_sim_kwargs: SimUR5Env's other kwargs (resolution, camera, ...) are accepted, unused
        super().__init__(batch_size=torch.Size([]))
        self.h = self.w = int(heightmap_size)
        self.num_objects, self.cube_px, self.max_steps = num_objects, cube_px, max_steps
        self.success_rate = success_rate  # fixed success probability instead of the cube rule
        self.gen = torch.Generator().manual_seed(int(seed))
        h, w = self.h, self.w
        self.observation_spec = Composite(
            color_heightmap=Bounded(0, 255, shape=(3, h, w), dtype=torch.uint8),
            depth_heightmap=Unbounded(shape=(1, h, w), dtype=torch.float32),
            suction_success=Categorical(2, shape=(1,), dtype=torch.bool),
            object_count=Unbounded(shape=(1,), dtype=torch.int64),
        )
        self.action_spec = Categorical(h * w)
        self.reward_spec = Unbounded(shape=(1,))
        self.full_done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )
        self._cubes: list[tuple[int, int]] = []
        self._t = 0

    def _set_seed(self, seed):
        self.gen.manual_seed(int(seed))

    def _obs(self):
        depth = torch.zeros(1, self.h, self.w)
        color = torch.full((3, self.h, self.w), 40, dtype=torch.uint8)
        for i, j in self._cubes:
            depth[0, i:i + self.cube_px, j:j + self.cube_px] = 0.05
            color[:, i:i + self.cube_px, j:j + self.cube_px] = 200
        return {"color_heightmap": color, "depth_heightmap": depth}

    def _reset(self, td=None):
        hi = self.h - self.cube_px
        self._cubes = [tuple(torch.randint(0, hi + 1, (2,), generator=self.gen).tolist())
                       for _ in range(self.num_objects)]
        self._t = 0
        f = torch.zeros(1, dtype=torch.bool)
        return TensorDict({**self._obs(), "suction_success": f.clone(),
                           "object_count": torch.tensor([len(self._cubes)]), "done": f,
                           "terminated": f.clone(), "truncated": f.clone()}, batch_size=[])

    def _step(self, td):
        a = int(td["action"])
        i, j = divmod(a, self.w)
        hit = [c for c in self._cubes
               if c[0] <= i < c[0] + self.cube_px and c[1] <= j < c[1] + self.cube_px]
        if self.success_rate is not None:
            ok = bool(torch.rand((), generator=self.gen) < self.success_rate)
        else:
            ok = bool(hit)
        if ok and hit:
            self._cubes.remove(hit[0])
        self._t += 1
        term = not self._cubes
        trunc = self._t >= self.max_steps and not term
        return TensorDict({
            **self._obs(),
            "reward": torch.tensor([2000.0 * ok]),
            "suction_success": torch.tensor([ok]),
            "object_count": torch.tensor([len(self._cubes)]),
            "done": torch.tensor([term or trunc]),
            "terminated": torch.tensor([term]),
            "truncated": torch.tensor([trunc]),
        }, batch_size=[])

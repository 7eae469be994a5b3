"""The physical stand-in cell: the PyBullet world, the kinematic UR5 model and the gap's random
draws that the simulated drivers (:mod:`~csar_torchrl.envs.real.simulated.hardware`) act on."""

from __future__ import annotations

import math

import numpy as np

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.objects import (
    REAL_CELL_FOOTPRINT_SCALE,
    make_object_specs,
    max_footprint_radius,
)
from csar_torchrl.envs.real.simulated.gap import RealityGap
from csar_torchrl.envs.sim.robot import UR5
from csar_torchrl.envs.sim.world import PyBulletWorld

__all__ = ["SimulatedCell"]


class SimulatedCell:
    """The physical cell: PyBullet world, kinematic UR5 model, the gap's random draws.

    Everything random in the cell comes from :attr:`rng`; :meth:`relayout` re-seeds it and
    rebuilds the scene (objects, colours, layout), so a seed fixes the whole cell.
    """

    def __init__(self, workspace: Workspace, gap: RealityGap, *, num_objects: int,
                 object_size: float, object_set: str, seed: int,
                 footprint_scale: float = REAL_CELL_FOOTPRINT_SCALE,
                 porous_fraction: float = 0.0):
        self.workspace = workspace
        self.gap = gap
        self.num_objects = int(num_objects)
        self.object_size = float(object_size)
        self.object_set = object_set
        self.footprint_scale = float(footprint_scale)
        self.porous_fraction = float(porous_fraction)
        self.seal = gap.seal_check()
        self.world = PyBulletWorld(workspace)
        self.relayout(seed)

    def relayout(self, seed: int) -> None:
        """Re-seed :attr:`rng`, rebuild the objects and lay them out at random (as an operator
        would set the cell up); the arm model starts at home, holding nothing."""
        self.rng = np.random.default_rng(int(seed))
        specs = make_object_specs(self.object_set, self.num_objects, self.rng,
                                  size=self.object_size, footprint_scale=self.footprint_scale,
                                  porous_fraction=self.porous_fraction)
        self.world.build(specs)
        self.robot = UR5(self.world, motion="kinematic")
        self.scatter_objects()

    @property
    def max_footprint_radius(self) -> float:
        """Largest footprint radius (centre to farthest point of its outline) any draw of this
        cell's object set can have: it holds after every reseed."""
        return max_footprint_radius(self.object_set, size=self.object_size,
                                    footprint_scale=self.footprint_scale)

    @property
    def max_object_height(self) -> float:
        return max(s.height for s in self.world.object_specs.values())

    def scatter_objects(self) -> None:
        """The operator's initial layout: objects at random, not touching (restarts the layout
        when random sequential placement gets stuck)."""
        ws = self.workspace
        (x0, x1), (y0, y1), _ = ws.bounds
        bodies = list(self.world.object_ids)
        radii = [self.world.object_specs[b].footprint_radius for b in bodies]
        for _ in range(100):
            placed: list[tuple[float, float, float]] = []
            for r in radii:
                for _ in range(300):
                    x = self.rng.uniform(x0 + r + 0.01, x1 - r - 0.01)
                    y = self.rng.uniform(y0 + r + 0.01, y1 - r - 0.01)
                    if all(math.hypot(x - px, y - py) >= r + pr + 0.005
                           for px, py, pr in placed):
                        placed.append((x, y, r))
                        break
                else:
                    break
            if len(placed) == len(bodies):
                break
        else:
            raise ValueError(
                f"SimulatedHardware: cannot lay out {len(bodies)} {self.object_set} (footprint "
                f"radius up to {max(radii):.3f} m) in the workspace; use fewer or smaller objects."
            )
        for body, (x, y, _) in zip(bodies, placed, strict=True):
            self.world.place_object(body, x, y, float(self.rng.uniform(-math.pi, math.pi)))

    def surface_height(self, xy, *, top: float, bottom: float) -> float:
        return self.seal.contact_height(self.world, np.array([xy[0], xy[1], 0.0]), top=top,
                                        bottom=bottom)

    def tip_contact_height(self, xy, *, top: float, bottom: float) -> float:
        """Lowest tip height before the cup (or the object it holds) touches the scene."""
        body = self.robot.attached
        if body is None:
            return self.surface_height(xy, top=top, bottom=bottom)
        held = self.world.object_specs[body].height
        below = self.surface_height(xy, top=top - held - 0.002, bottom=bottom - held)
        return below + held

    def move_model(self, xyz) -> None:
        """Put the UR5 model's cup tip at ``xyz`` (kinematic)."""
        self.robot.move_to(np.asarray(xyz, dtype=np.float64))
        tip, _ = self.robot.tip_pose()
        if np.linalg.norm(tip - xyz) > 0.003:
            self.robot.move_linear(np.asarray(xyz, dtype=np.float64))

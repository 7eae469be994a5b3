"""The suction cup seal check: when does a cup in contact actually hold an object?

Rule (both must hold; any contact alone never attaches):

1. **Normal**: the closest contact between the cup and the surface has a surface normal within
   ``max_normal_angle_deg`` of the cup axis (the cup presses on the face, not on an edge or a
   side).
2. **Rim on a flat surface**: ``rim_points`` rays parallel to the cup axis, on a circle of
   ``rim_radius`` around the suction point, all hit the *same* object, and their hit heights
   along the axis differ from the centre's by at most ``flatness_tolerance`` (no edge, step or
   gap under the rim; a leaking rim cannot hold vacuum).

The table is not an object: a seal on the bare table never picks anything, and neither does
one on a porous object (:attr:`~csar_torchrl.envs.objects.ObjectSpec.porous`: the rim rests
flat, air leaks through the top).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from csar_torchrl.envs.sim.world import SCENE_GROUP, PyBulletWorld

__all__ = ["SealCheck", "SealResult"]


@dataclass
class SealResult:
    sealed: bool
    body: int | None
    reason: str
    normal_angle_deg: float | None = None
    rim_deviation: float | None = None
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SealCheck:
    """Seal-check parameters (see the module docstring).

    Args:
        max_normal_angle_deg: largest angle between surface normal and cup axis.
        rim_radius: radius of the rim circle sampled by rays (metres).
        rim_points: number of rim rays.
        flatness_tolerance: largest rim height deviation from the centre (metres).
        contact_distance: a surface within this distance of the cup counts as contact.
    """

    max_normal_angle_deg: float = 20.0
    rim_radius: float = 0.010
    rim_points: int = 12
    flatness_tolerance: float = 0.003
    contact_distance: float = 0.004

    def __post_init__(self) -> None:
        if not 0.0 < self.max_normal_angle_deg < 90.0:
            raise ValueError(
                f"max_normal_angle_deg must be in (0, 90), got {self.max_normal_angle_deg}."
            )
        if self.rim_radius <= 0 or self.rim_points < 3:
            raise ValueError("SealCheck needs rim_radius > 0 and rim_points >= 3.")

    def surface_under(
        self, world: PyBulletWorld, center: np.ndarray, *, top: float, bottom: float
    ) -> list[tuple[int, float, np.ndarray]]:
        """Cast the centre ray and the rim rays straight down from height ``top`` to
        ``bottom`` around ``center`` (x, y); return ``(body, hit_z, normal)`` per ray
        (``body = -1`` for a miss), centre first."""
        angles = np.linspace(0.0, 2.0 * math.pi, self.rim_points, endpoint=False)
        xy = np.concatenate(
            [np.zeros((1, 2)),
             self.rim_radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)]
        ) + np.asarray(center[:2])
        starts = [(x, y, top) for x, y in xy]
        ends = [(x, y, bottom) for x, y in xy]
        hits = world.client.rayTestBatch(
            starts, ends, numThreads=1, collisionFilterMask=SCENE_GROUP
        )
        out = []
        for h in hits:
            body, frac = h[0], h[2]
            z = top + (bottom - top) * frac
            out.append((int(body), float(z), np.asarray(h[4], dtype=np.float64)))
        return out

    def contact_height(self, world: PyBulletWorld, center: np.ndarray, *, top: float,
                       bottom: float) -> float:
        """Height at which a cup descending at ``center`` first touches something: the highest
        surface under its rim disc (``bottom`` if nothing is hit)."""
        hits = self.surface_under(world, center, top=top, bottom=bottom)
        zs = [z for body, z, _ in hits if body >= 0]
        return max(zs) if zs else bottom

    def check(
        self, world: PyBulletWorld, robot_id: int, cup_link: int, tip_position: np.ndarray,
        object_ids: list[int],
    ) -> SealResult:
        """Run the seal check for a cup whose rim centre is at ``tip_position`` (axis down)."""
        c = world.client
        best = None
        for body in [*object_ids, world.table_id]:
            for pt in c.getClosestPoints(robot_id, body, self.contact_distance,
                                         linkIndexA=cup_link):
                if best is None or pt[8] < best[8]:
                    best = pt
        if best is None:
            return SealResult(False, None, "no contact")
        body = int(best[2])
        normal = np.asarray(best[7], dtype=np.float64)  # on B, pointing towards the cup
        cos = float(np.clip(normal @ np.array([0.0, 0.0, 1.0]), -1.0, 1.0))
        angle = math.degrees(math.acos(cos))
        if angle > self.max_normal_angle_deg:
            return SealResult(False, body, "contact normal off the cup axis",
                              normal_angle_deg=angle)
        top = float(tip_position[2]) + 0.02
        hits = self.surface_under(world, tip_position, top=top, bottom=top - 0.08)
        center_body, center_z, _ = hits[0]
        bodies = {b for b, _, _ in hits}
        if center_body < 0 or len(bodies) != 1:
            return SealResult(False, body, "rim not on one surface", normal_angle_deg=angle)
        deviation = max(abs(z - center_z) for _, z, _ in hits)
        if deviation > self.flatness_tolerance:
            return SealResult(False, body, "rim not on a flat surface", normal_angle_deg=angle,
                              rim_deviation=deviation)
        if center_body not in object_ids:
            return SealResult(False, center_body, "sealed on the table, not an object",
                              normal_angle_deg=angle, rim_deviation=deviation)
        if center_body in world.porous_ids():
            return SealResult(False, center_body, "porous top: air leaks through",
                              normal_angle_deg=angle, rim_deviation=deviation)
        return SealResult(True, center_body, "sealed", normal_angle_deg=angle,
                          rim_deviation=deviation)

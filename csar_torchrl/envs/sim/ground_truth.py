"""What a simulated cell knows and a robot does not: where the objects' tops are, where a cup seals.

A backend that simulates its cell offers it as the optional method ``ground_truth()``
(:class:`~csar_torchrl.envs.suction_env.SuctionBackend`): the sim's
:meth:`~csar_torchrl.envs.sim.PyBulletBackend.ground_truth` and a simulated hardware cell's
(:class:`~csar_torchrl.envs.real.sim_hardware.SimulatedHardware`, through the hardware
backend). A real robot's backend has none. Every map is cast by rays into the live world, so it
describes the scene as it is now.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from csar_torchrl.envs.heightmap import Workspace

__all__ = ["GroundTruth"]


class GroundTruth:
    """The ground truth of one simulated cell, read from its PyBullet world.

    Args:
        world: the cell's :class:`~csar_torchrl.envs.sim.world.PyBulletWorld`.
        seal: the cell's cup (:class:`~csar_torchrl.envs.sim.suction.SealCheck`).
        workspace: the heightmap grid the maps are cast on.

    Examples:
        >>> from csar_torchrl.envs import SimUR5Env
        >>> env = SimUR5Env(heightmap_size=32, heightmap_resolution=0.014,
        ...                 camera="orthographic", motion="kinematic", num_objects=3)
        >>> truth = env.backend.ground_truth()
        >>> truth.sealable().shape, truth.rim_radius
        ((32, 32), 0.01)
        >>> env.close()
    """

    def __init__(self, world: Any, seal: Any, workspace: Workspace) -> None:
        self.world, self.seal, self.workspace = world, seal, workspace

    @property
    def rim_radius(self) -> float:
        """The rim radius (metres) of the cell's cup."""
        return float(self.seal.rim_radius)

    def top_bodies(self) -> np.ndarray:
        """int64 ``[H, W]``: the object whose top each cell's centre lies on now (``-1``: none;
        porous ones included)."""
        return self.world.sealable_bodies(rim_radius=1e-5, flatness_tolerance=1.0,
                                          rim_points=3, workspace=self.workspace,
                                          include_porous=True)

    def on_object(self) -> np.ndarray:
        """bool ``[H, W]``: the cells whose centre lies on an object's top now."""
        return self.top_bodies() >= 0

    def on_porous(self, tops: np.ndarray | None = None) -> np.ndarray:
        """bool ``[H, W]``: the cells whose centre lies on a porous object's top now
        (``tops``: a :meth:`top_bodies` map already cast)."""
        tops = self.top_bodies() if tops is None else tops
        return np.isin(tops, sorted(self.world.porous_ids()))

    def object_tops(self) -> dict[int, tuple[str, np.ndarray]]:
        """Each object in the workspace: ``body -> (kind, bool [H, W] cells on its top)``.

        ``kind`` is the object's :class:`~csar_torchrl.envs.objects.ObjectSpec` kind (``"cube"``,
        ``"l_shape"``, ``"stepped"``, ...); objects hidden from the camera have no cells and are
        left out.
        """
        out, tops = {}, self.top_bodies()
        for body in self.world.objects_in_workspace():
            mask = tops == body
            if mask.any():
                spec = self.world.object_specs[body]
                out[int(body)] = (str(spec.meta.get("kind", spec.name.split("_")[0])), mask)
        return out

    def sealable(self) -> np.ndarray:
        """bool ``[H, W]``: the cells the cell's cup seals on now."""
        return self.world.sealable_cells(
            rim_radius=self.seal.rim_radius, flatness_tolerance=self.seal.flatness_tolerance,
            rim_points=self.seal.rim_points, workspace=self.workspace)

    def most_central_sealable(self) -> int:
        """The flat index of the sealable cell farthest from any unsealable one (distance
        transform); the centre cell when none seals."""
        ok = self.sealable()
        h, w = ok.shape
        if not ok.any():
            return (h // 2) * w + w // 2
        dist = cv2.distanceTransform(np.pad(ok, 1).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
        return int(np.argmax(dist))

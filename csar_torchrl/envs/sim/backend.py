"""The PyBullet backend of :class:`~csar_torchrl.envs.suction_env.SuctionPickEnv`.

The suction primitive (:meth:`PyBulletBackend.pick`), step by step:

1. move above the suction point (``approach_height`` over it), tool pointing down;
2. descend until the cup touches something (physics: contact reported by the solver;
   kinematic: the highest surface under the cup disc, found by ray casts), at most
   ``search_depth`` below the heightmap's z;
3. seal check (:class:`~csar_torchrl.envs.sim.suction.SealCheck`); on a seal attach the object;
4. lift by ``lift_height``; success only if the object rose by at least ``min_rise``;
5. carry a picked object to the drop location outside the workspace and release it;
6. return home.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from csar_torchrl.envs.camera import PinholeCamera
from csar_torchrl.envs.heightmap import Workspace, check_camera_sees_workspace
from csar_torchrl.envs.objects import make_object_specs
from csar_torchrl.envs.rewards import RewardFn, reward_measure
from csar_torchrl.envs.sim.ground_truth import GroundTruth
from csar_torchrl.envs.sim.robot import UR5
from csar_torchrl.envs.sim.suction import SealCheck
from csar_torchrl.envs.sim.world import PyBulletWorld
from csar_torchrl.envs.suction_env import Heightmaps, PickOutcome, SuctionBackend

__all__ = ["PyBulletBackend", "CAMERA_MODES"]

CAMERA_MODES = ("pinhole", "orthographic")
#: random layouts tried before a scene's objects are declared not to fit the workspace
LAYOUT_ATTEMPTS = 20


def _scale_range(footprint_scale: float | Sequence[float]) -> tuple[float, float]:
    """``footprint_scale`` as ``(lo, hi)``: a number ``s`` is ``(s, s)``."""
    if isinstance(footprint_scale, (int, float)):
        return float(footprint_scale), float(footprint_scale)
    values = tuple(float(v) for v in footprint_scale)
    if len(values) != 2 or not values[0] <= values[1]:
        raise ValueError(f"footprint_scale must be a number or (lo, hi) with lo <= hi, got "
                         f"{footprint_scale!r}.")
    return values


class PyBulletBackend(SuctionBackend):
    """Simulated UR5 + suction cup + objects + RGB-D camera in PyBullet.

    Args:
        workspace: the heightmap grid and table height.

    Keyword Args:
        object_set: a set of :mod:`~csar_torchrl.envs.objects` (``"cubes"``, ``"cylinders"``,
            ``"novel"``, ``"mixed"``, ``"unseen"``).
        num_objects: objects per episode.
        object_size: cube side (metres) for ``"cubes"``.
        footprint_scale: top enlargement of every shape but cubes
            (:func:`~csar_torchrl.envs.objects.make_object_specs`): a number, or ``(lo, hi)``
            to draw one uniformly per scene (domain randomization of the object sizes, e.g.
            ``(1.0, 1.5)`` spans the sim's sizes and the simulated real cell's).
        porous_fraction: share of each scene's objects that are porous (pale; no cup seals
            on them: :func:`~csar_torchrl.envs.objects.make_object_specs`); 0: none.
        camera: ``"pinhole"`` (render RGB-D, project with :mod:`~csar_torchrl.envs.heightmap`)
            or ``"orthographic"`` (render the heightmap directly).
        pinhole_camera: the :class:`~csar_torchrl.envs.camera.PinholeCamera`; default 640x480
            top-down, 0.6 m above the workspace centre.
        motion: ``"physics"`` or ``"kinematic"``.
        seal: the :class:`~csar_torchrl.envs.sim.suction.SealCheck` parameters.
        approach_height, search_depth, lift_height, min_rise: primitive distances (metres).
        max_motion_steps: physics-step budget per move.
        descent_speed: tool speed while descending to contact (m/s).
        placement_margin: minimum gap between objects and to the workspace edge (metres).
        seed: initial seed.
    """

    def __init__(
        self,
        workspace: Workspace,
        *,
        object_set: str = "cubes",
        num_objects: int = 10,
        object_size: float = 0.05,
        footprint_scale: float | Sequence[float] = 1.0,
        porous_fraction: float = 0.0,
        camera: str = "pinhole",
        pinhole_camera: PinholeCamera | None = None,
        motion: str = "physics",
        seal: SealCheck | None = None,
        approach_height: float = 0.10,
        search_depth: float = 0.03,
        lift_height: float = 0.15,
        min_rise: float = 0.05,
        max_motion_steps: int = 1200,
        descent_speed: float = 0.2,
        placement_margin: float = 0.01,
        seed: int = 0,
    ) -> None:
        if camera not in CAMERA_MODES:
            raise ValueError(f"Unknown camera {camera!r}; choose 'pinhole' or 'orthographic'.")
        self.workspace = workspace
        self.object_set = object_set
        self.num_objects = int(num_objects)
        self.object_size = float(object_size)
        self.footprint_scale = _scale_range(footprint_scale)
        self.porous_fraction = float(porous_fraction)
        for scale in self.footprint_scale:  # validates the set name / size / scale early
            make_object_specs(object_set, self.num_objects, np.random.default_rng(0),
                              size=self.object_size, footprint_scale=scale,
                              porous_fraction=self.porous_fraction)
        self.camera_mode = camera
        self.pinhole_camera = pinhole_camera or PinholeCamera.top_down(
            center=workspace.center, height=workspace.table_z + 0.6
        )
        if camera == "pinhole":
            check_camera_sees_workspace(self.pinhole_camera, workspace)
        self.seal = seal or SealCheck()
        self.approach_height = float(approach_height)
        self.search_depth = float(search_depth)
        self.lift_height = float(lift_height)
        self.min_rise = float(min_rise)
        self.descent_speed = float(descent_speed)
        self.placement_margin = float(placement_margin)
        self.world = PyBulletWorld(workspace)
        self.robot = UR5(self.world, motion=motion, max_steps=max_motion_steps)
        (x0, x1), (y0, _), (z0, _) = workspace.bounds
        self.drop_position = (0.5 * (x0 + x1), y0 - 0.12, z0 + 0.2)
        self._rng = np.random.default_rng(seed)
        self._dropped = 0
        try:
            self._check_reach()
        except ValueError:
            self.world.close()
            raise

    # ------------------------------------------------------------------ backend API
    def seed(self, seed: int) -> None:
        self._rng = np.random.default_rng(int(seed))

    def reset_scene(self) -> None:
        lo, hi = self.footprint_scale
        # a fixed scale draws nothing: its scenes are those of the sets without the option
        scale = lo if lo == hi else float(self._rng.uniform(lo, hi))
        specs = make_object_specs(self.object_set, self.num_objects, self._rng,
                                  size=self.object_size, footprint_scale=scale,
                                  porous_fraction=self.porous_fraction)
        self.world.build(specs)
        self.robot.reset()
        self._dropped = 0
        radii = [s.footprint_radius for s in specs]
        for _ in range(LAYOUT_ATTEMPTS):
            layout = self._layout(radii)
            if layout is not None:
                break
        else:
            raise ValueError(
                f"Could not place {self.num_objects} objects without overlap in the "
                f"workspace ({LAYOUT_ATTEMPTS} layouts tried); lower num_objects (or the "
                "object size / footprint_scale)."
            )
        for body, (x, y, yaw) in zip(self.world.object_ids, layout, strict=True):
            self.world.place_object(body, x, y, yaw)
        self.world.step(5 if self.robot.motion == "physics" else 1)

    def _layout(self, radii: list[float]) -> list[tuple[float, float, float]] | None:
        """Random non-overlapping ``(x, y, yaw)`` per footprint radius; ``None`` when an
        object found no free spot (the caller starts a new layout)."""
        (x0, x1), (y0, y1), _ = self.workspace.bounds
        placed: list[tuple[float, float, float]] = []
        layout = []
        for r in radii:
            lo_x, hi_x = x0 + r + self.placement_margin, x1 - r - self.placement_margin
            lo_y, hi_y = y0 + r + self.placement_margin, y1 - r - self.placement_margin
            if lo_x >= hi_x or lo_y >= hi_y:
                raise ValueError(
                    f"An object of footprint radius {r:.3f} m does not fit the "
                    f"{self.workspace.size[0]:.3f} m workspace; use smaller objects or a "
                    "larger workspace."
                )
            for _ in range(2000):
                x, y = self._rng.uniform(lo_x, hi_x), self._rng.uniform(lo_y, hi_y)
                if all(math.hypot(x - px, y - py) >= r + pr + self.placement_margin
                       for px, py, pr in placed):
                    break
            else:
                return None
            placed.append((x, y, r))
            layout.append((x, y, float(self._rng.uniform(-math.pi, math.pi))))
        return layout

    def observe(self) -> Heightmaps:
        if self.camera_mode == "orthographic":
            color, depth = self.world.orthographic_heightmaps()
        else:
            color, depth = self.world.pinhole_heightmaps(self.pinhole_camera)
        return Heightmaps(color, depth)

    def object_count(self) -> int:
        return len(self.world.objects_in_workspace())

    def reward_map(self, reward_fn: RewardFn) -> np.ndarray:
        """The reward a pick at each cell would earn in the current scene, from ground truth.

        A cell earns ``reward_fn(True, mu)`` where the cup's rim seals on one object
        (:meth:`~csar_torchrl.envs.sim.world.PyBulletWorld.sealable_bodies` with this
        backend's :class:`~csar_torchrl.envs.sim.suction.SealCheck`; mu: the distance from the
        cell centre to that object's nearest flat-top centre, as :meth:`pick` measures it; for
        a reward whose ``measure`` is ``"clearance"``, the rim's play on the top instead) and
        ``reward_fn(False, None)`` elsewhere. Physics-free: the lift of a sealed pick and the
        descent are not simulated, so a real pick can differ at a top's edge.

        Returns:
            float32 ``[H, W]``.
        """
        seal, ws = self.seal, self.workspace
        bodies = self.world.sealable_bodies(
            rim_radius=seal.rim_radius, flatness_tolerance=seal.flatness_tolerance,
            rim_points=seal.rim_points, object_ids=self.world.objects_in_workspace())
        out = np.full(ws.shape, reward_fn(False, None), dtype=np.float32)
        clearance = reward_measure(reward_fn) == "clearance"
        for body in np.unique(bodies[bodies >= 0]):
            i, j = np.nonzero(bodies == body)
            xy = ws.pixel_to_world(i, j)[:, :2]
            if clearance:
                measured = self.world.top_edge_distance(int(body), xy) - seal.rim_radius
            else:
                centres = self.world.top_centres(int(body))
                measured = np.linalg.norm(xy[:, None, :] - centres[None, :, :], axis=-1).min(1)
            out[i, j] = [reward_fn(True, float(d)) for d in measured]
        return out

    def ground_truth(self) -> GroundTruth:
        """The cell's ground truth (object tops, sealable cells) for this backend's cup."""
        return GroundTruth(self.world, self.seal, self.workspace)

    def close(self) -> None:
        self.world.close()

    # ------------------------------------------------------------------ the suction primitive
    def pick(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        robot, world, seal = self.robot, self.world, self.seal
        steps0 = world.physics_steps
        position = np.asarray(position, dtype=np.float64)
        x, y, z = position
        above = np.array([x, y, z + self.approach_height])
        info: dict = {"pixel": tuple(int(v) for v in pixel)}
        if not robot.move_to(above).reached:
            robot.go_home()
            return PickOutcome(False, info={**info, "reason": "approach failed"})
        bottom = z - self.search_depth
        if robot.motion == "kinematic":
            contact_z = seal.contact_height(world, position, top=above[2], bottom=bottom)
            # Press 1 mm in so that the cup is in contact, as after a physical descent.
            robot.move_linear([x, y, max(contact_z - 0.001, bottom)])
        else:
            robot.move_linear([x, y, bottom], speed=self.descent_speed, stop_on_contact=True)
        tip, _ = robot.tip_pose()
        objects = world.objects_in_workspace()
        result = seal.check(world, robot.robot_id, robot.CUP_LINK, tip, objects)
        info.update(seal=result.reason, normal_angle_deg=result.normal_angle_deg)
        if not result.sealed:
            robot.move_linear(above)
            robot.go_home()
            info["physics_steps"] = world.physics_steps - steps0
            return PickOutcome(False, info=info)
        body = result.body
        start = world.object_position(body)
        # the graded reward's mu: to the nearest centre of a flat top (the object's centre for a
        # cube or a cylinder; a stepped block's or an L's box centre is not on a top it offers)
        distance = float(np.hypot(*(world.top_centres(body) - (x, y)).T).min())
        clearance = float(world.top_edge_distance(body, np.array([[x, y]]))[0]) - seal.rim_radius
        robot.attach(body)
        robot.move_linear(tip + np.array([0.0, 0.0, self.lift_height]))
        rise = float(world.object_position(body)[2] - start[2])
        success = rise >= self.min_rise
        info["rise"] = rise
        if success:
            robot.move_to(self.drop_position)
            robot.release()
            self._park(body)
        else:
            robot.release()
        robot.go_home()
        info["physics_steps"] = world.physics_steps - steps0
        return PickOutcome(success, distance=distance, clearance=clearance, object_id=int(body),
                           info=info)

    def _park(self, body: int) -> None:
        """Lay a dropped object in the bin area outside the workspace (slot grid)."""
        (x0, _), (y0, _), _ = self.workspace.bounds
        k = self._dropped
        self._dropped += 1
        self.world.place_object(body, x0 + 0.04 + 0.08 * (k % 6), y0 - 0.08 - 0.08 * (k // 6),
                                0.0)
        if self.robot.motion == "physics":
            self.world.step(2)

    def _check_reach(self) -> None:
        """Every workspace corner must be reachable with the tool pointing down."""
        for corner in self.workspace.corners(self.workspace.table_z + 0.02):
            q = self.robot.ik(corner, seed=self.robot._seed_towards(corner))
            self.robot._set_joints(q)
            pos, _ = self.robot.tip_pose()
            err = float(np.linalg.norm(pos - corner))
            self.robot._set_joints(self.robot.home)
            if err > 0.01:
                raise ValueError(
                    f"The UR5 at {self.world.robot_base} cannot reach workspace corner "
                    f"{corner.round(3).tolist()} (IK error {err:.3f} m); move the workspace "
                    "closer to the robot base."
                )

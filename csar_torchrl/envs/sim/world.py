"""The PyBullet scene: one physics client with a table, the UR5, objects and the cameras.

Every :class:`PyBulletWorld` owns its own ``DIRECT`` client (``pybullet_utils.bullet_client``),
so any number of worlds coexist in one process. :meth:`PyBulletWorld.build` resets the whole
simulation, so a scene depends only on the seed, never on what happened before.
"""

from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pybullet as p
from pybullet_utils import bullet_client

from csar_torchrl.envs.camera import (
    PinholeCamera,
    depth_buffer_to_metric,
    opengl_projection_matrix,
    opengl_view_matrix,
)
from csar_torchrl.envs.heightmap import Workspace, project_to_heightmap
from csar_torchrl.envs.objects import ObjectSpec, TopFaces, top_faces
from csar_torchrl.envs.sim.ur5_urdf import URDF_PATH

__all__ = ["PyBulletWorld", "ROBOT_GROUP", "SCENE_GROUP"]

#: Collision groups: table and objects are in SCENE_GROUP, the robot in ROBOT_GROUP, so ray tests
#: with mask SCENE_GROUP see only the scene (Bullet would put the static table in group 2).
SCENE_GROUP = 1
ROBOT_GROUP = 8
TABLE_COLOR = (0.45, 0.45, 0.45, 1.0)
ORTHO_NEAR, ORTHO_FAR = 0.01, 100.0


_CONNECT_LOCK = threading.Lock()


def direct_client() -> bullet_client.BulletClient:
    """A new PyBullet ``DIRECT`` client, without the ``argv[0]=`` line its C++ side prints.

    Envs are rebuilt at every seeded reset, so that line would otherwise flood a training
    log; file descriptor 1 is pointed at ``/dev/null`` for the duration of the connect only.
    """
    with _CONNECT_LOCK:
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, "wb") as devnull:
                os.dup2(devnull.fileno(), 1)
                return bullet_client.BulletClient(connection_mode=p.DIRECT)
        finally:
            os.dup2(saved, 1)
            os.close(saved)


class PyBulletWorld:
    """Table + UR5 + objects in one PyBullet ``DIRECT`` client.

    Args:
        workspace: the heightmap :class:`~csar_torchrl.envs.heightmap.Workspace`; its ``z_min``
            is the table surface.

    Keyword Args:
        robot_base: world position of the UR5 base (on the table).
        time_step: physics time step (seconds).
        solver_iterations: PyBullet solver iterations per step.
        table_visual: draw the table in every frame. By default (``False``) the table is
            transparent, so TinyRenderer skips its image-filling triangles (2-3x faster frames),
            and the pixels where nothing was drawn are filled from a frame of the table alone,
            rendered once per camera in a separate client. The table never moves, so both give
            the same images (checked in the tests).
    """

    def __init__(
        self,
        workspace: Workspace,
        *,
        robot_base: tuple[float, float, float] = (0.0, 0.0, 0.0),
        time_step: float = 1.0 / 240.0,
        solver_iterations: int = 50,
        table_visual: bool = False,
    ) -> None:
        self.workspace = workspace
        self.robot_base = tuple(float(v) for v in robot_base)
        self.time_step = float(time_step)
        self.solver_iterations = int(solver_iterations)
        self.table_visual = bool(table_visual)
        self.client = direct_client()
        self._backgrounds: dict = {}
        self.table_id = -1
        self.robot_id = -1
        self.object_ids: list[int] = []
        self.object_specs: dict[int, ObjectSpec] = {}
        self._top_centres: dict[int, np.ndarray] = {}
        self._top_faces: dict[int, TopFaces] = {}
        self.physics_steps = 0
        self.build([])

    # ------------------------------------------------------------------ scene
    def build(self, specs: list[ObjectSpec]) -> None:
        """Reset the simulation and create table, robot and ``specs`` (parked out of the way;
        place them with :meth:`place_object`)."""
        c = self.client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -9.81)
        c.setPhysicsEngineParameter(
            fixedTimeStep=self.time_step, numSolverIterations=self.solver_iterations,
            deterministicOverlappingPairs=1,
        )
        tz = self.workspace.table_z
        self.table_id = self._create_table(c, visible=self.table_visual)
        c.changeDynamics(self.table_id, -1, lateralFriction=0.8)
        c.setCollisionFilterGroupMask(self.table_id, -1, SCENE_GROUP, SCENE_GROUP | ROBOT_GROUP)
        self.robot_id = c.loadURDF(
            str(URDF_PATH), basePosition=self.robot_base, useFixedBase=True,
            flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES,
        )
        for link in range(-1, c.getNumJoints(self.robot_id)):
            c.setCollisionFilterGroupMask(self.robot_id, link, ROBOT_GROUP, SCENE_GROUP)
        for link in (-1, 0):  # the base and shoulder sit on the table
            c.setCollisionFilterPair(self.robot_id, self.table_id, link, -1, 0)
        self.object_ids = []
        self.object_specs = {}
        self._top_centres = {}
        self._top_faces = {}
        for k, spec in enumerate(specs):
            body = self._create_object(spec, (10.0 + 0.5 * k, 10.0, tz + spec.height / 2))
            self.object_ids.append(body)
            self.object_specs[body] = spec
        self.physics_steps = 0

    def _create_table(self, client, *, visible: bool) -> int:
        """One static box under the robot base, the workspace and the drop area (rows of
        parked objects on the -y side of the workspace), its top at the table height."""
        (x0, x1), (y0, y1), _ = self.workspace.bounds
        bx, by, _ = self.robot_base
        lo = (min(x0, bx) - 0.3, min(y0, by) - 0.6)
        hi = (max(x1, bx) + 0.3, max(y1, by) + 0.3)
        half = [(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, 0.025]
        center = [(hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, self.workspace.table_z - 0.025]
        col = client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
        # Transparent when not drawn: TinyRenderer then skips it (a body without a visual shape
        # would be drawn from its collision shape instead).
        vis = client.createVisualShape(
            p.GEOM_BOX, halfExtents=half,
            rgbaColor=TABLE_COLOR if visible else (*TABLE_COLOR[:3], 0.0),
        )
        return client.createMultiBody(0, col, vis, center)

    def _part_shapes(self, part, frame_pos, color) -> tuple[int, int]:
        c = self.client
        if part.kind == "box":
            col = c.createCollisionShape(p.GEOM_BOX, halfExtents=part.half_extents,
                                         collisionFramePosition=frame_pos)
            vis = c.createVisualShape(p.GEOM_BOX, halfExtents=part.half_extents,
                                      rgbaColor=color, visualFramePosition=frame_pos)
        elif part.kind == "cylinder":
            col = c.createCollisionShape(p.GEOM_CYLINDER, radius=part.radius, height=part.height,
                                         collisionFramePosition=frame_pos)
            vis = c.createVisualShape(p.GEOM_CYLINDER, radius=part.radius, length=part.height,
                                      rgbaColor=color, visualFramePosition=frame_pos)
        elif part.kind == "prism":
            verts, idx = _prism_mesh(part.vertices, part.height)
            col = c.createCollisionShape(p.GEOM_MESH, vertices=verts,
                                         collisionFramePosition=frame_pos)
            vis = c.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=color,
                                      visualFramePosition=frame_pos)
        else:
            raise ValueError(f"Unknown object part kind {part.kind!r}.")
        return col, vis

    def _create_object(self, spec: ObjectSpec, position) -> int:
        """One rigid body per object, its frame at the centre of the bounding box; extra parts
        are links welded to the base (PyBullet shape arrays take no meshes)."""
        c = self.client
        # Parts are given from the object's bottom centre; the body frame is h/2 higher.
        frames = [(q.offset[0], q.offset[1], q.offset[2] - spec.height / 2) for q in spec.parts]
        col0, vis0 = self._part_shapes(spec.parts[0], frames[0], spec.color)
        links = [self._part_shapes(q, (0.0, 0.0, 0.0), spec.color) for q in spec.parts[1:]]
        n = len(spec.parts)
        body = c.createMultiBody(
            baseMass=spec.mass / n, baseCollisionShapeIndex=col0, baseVisualShapeIndex=vis0,
            basePosition=position,
            linkMasses=[spec.mass / n] * (n - 1),
            linkCollisionShapeIndices=[lk[0] for lk in links],
            linkVisualShapeIndices=[lk[1] for lk in links],
            linkPositions=frames[1:], linkOrientations=[(0, 0, 0, 1)] * (n - 1),
            linkInertialFramePositions=[(0, 0, 0)] * (n - 1),
            linkInertialFrameOrientations=[(0, 0, 0, 1)] * (n - 1),
            linkParentIndices=[0] * (n - 1), linkJointTypes=[p.JOINT_FIXED] * (n - 1),
            linkJointAxis=[(0, 0, 1)] * (n - 1),
        )
        for link in range(-1, n - 1):
            c.changeDynamics(body, link, lateralFriction=0.6)
        return body

    def place_object(self, body: int, x: float, y: float, yaw: float) -> None:
        """Put an object flat on the table at ``(x, y)``, top face up."""
        spec = self.object_specs[body]
        quat = self.client.getQuaternionFromEuler((0.0, 0.0, yaw))
        self.client.resetBasePositionAndOrientation(
            body, (x, y, self.workspace.table_z + spec.height / 2 + 1e-4), quat
        )
        self.client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))

    def object_position(self, body: int) -> np.ndarray:
        return np.asarray(self.client.getBasePositionAndOrientation(body)[0])

    def top_centres(self, body: int) -> np.ndarray:
        """World ``[K, 2]`` (x, y) of the centres of the object's flat tops
        (:func:`~csar_torchrl.envs.objects.top_centres`), at its current pose."""
        if body not in self._top_centres:
            centres = self._faces(body).centres()
            # object frame: the body frame is at the bounding box centre, h/2 above the bottom
            self._top_centres[body] = np.column_stack([centres, np.zeros(len(centres))])
        pos, quat = self.client.getBasePositionAndOrientation(body)
        rot = np.asarray(self.client.getMatrixFromQuaternion(quat)).reshape(3, 3)
        return (self._top_centres[body] @ rot.T + np.asarray(pos))[:, :2]

    def top_edge_distance(self, body: int, xy: np.ndarray) -> np.ndarray:
        """Distance (metres) from each world ``(x, y)`` point (``[N, 2]``) to the edge of the
        object's top face under it, at its current pose
        (:meth:`~csar_torchrl.envs.objects.TopFaces.edge_distance`); 0 off the object."""
        pos, quat = self.client.getBasePositionAndOrientation(body)
        rot = np.asarray(self.client.getMatrixFromQuaternion(quat)).reshape(3, 3)
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        world = np.column_stack([pts, np.full(len(pts), pos[2])])
        local = (world - np.asarray(pos)) @ rot  # the inverse rotation: rot.T applied per row
        return self._faces(body).edge_distance(local[:, :2])

    def _faces(self, body: int) -> TopFaces:
        """The object's rasterised top faces, on first use (successful sim picks only): the
        flat-top centres and the edge distances read the same raster."""
        if body not in self._top_faces:
            self._top_faces[body] = top_faces(self.object_specs[body])
        return self._top_faces[body]

    def porous_ids(self) -> set[int]:
        """The objects no cup seals on (:attr:`~csar_torchrl.envs.objects.ObjectSpec.porous`)."""
        return {b for b, spec in self.object_specs.items() if spec.porous}

    def objects_in_workspace(self) -> list[int]:
        """Objects whose centre lies inside the workspace rectangle, below its top."""
        out = []
        for body in self.object_ids:
            pos = self.object_position(body)
            top = self.workspace.bounds[2][1]
            if bool(self.workspace.contains(pos[0], pos[1])) and pos[2] < top:
                out.append(body)
        return out

    def sealable_cells(
        self, *, rim_radius: float, flatness_tolerance: float, rim_points: int = 12,
        object_ids: list[int] | None = None, workspace: Workspace | None = None,
        include_porous: bool = False,
    ) -> np.ndarray:
        """Ground truth: the heightmap cells whose centre a cup of ``rim_radius`` seals on.

        A cell is sealable when vertical rays at its centre and at ``rim_points`` points of the
        rim circle around it all hit the same object (not the table) and the rim heights differ
        from the centre's by at most ``flatness_tolerance`` -- the rim rule of
        :class:`~csar_torchrl.envs.sim.suction.SealCheck` on flat tops. A porous object
        (:attr:`~csar_torchrl.envs.objects.ObjectSpec.porous`) seals nowhere, unless
        ``include_porous`` asks for the geometry alone (which cells lie on an object's top).
        For oracles, diagnostics and the sim's dense reward map (:meth:`sealable_bodies`); no
        policy observes it.

        Returns:
            bool ``[H, W]`` over ``workspace`` (default: the world's own grid).
        """
        return self.sealable_bodies(rim_radius=rim_radius, flatness_tolerance=flatness_tolerance,
                                    rim_points=rim_points, object_ids=object_ids,
                                    workspace=workspace, include_porous=include_porous) >= 0

    def sealable_bodies(
        self, *, rim_radius: float, flatness_tolerance: float, rim_points: int = 12,
        object_ids: list[int] | None = None, workspace: Workspace | None = None,
        include_porous: bool = False,
    ) -> np.ndarray:
        """:meth:`sealable_cells`, naming the object: int64 ``[H, W]``, the body a cup at the
        cell's centre seals on, ``-1`` where it seals on none."""
        ws = workspace or self.workspace
        h, w = ws.shape
        (x0, _), (y0, _), (z0, z1) = ws.bounds
        res = ws.resolution
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        cx, cy = (x0 + (jj + 0.5) * res).ravel(), (y0 + (ii + 0.5) * res).ravel()
        top, bottom = z1 + 0.05, z0 - 0.01
        objects = set(self.object_ids if object_ids is None else object_ids)
        if not include_porous:
            objects -= self.porous_ids()

        def cast(xs, ys):
            bodies, zs = np.empty(len(xs), np.int64), np.empty(len(xs))
            for k in range(0, len(xs), 8192):  # PyBullet caps the rays of one batch
                sl = slice(k, k + 8192)
                hits = self.client.rayTestBatch(
                    [(x, y, top) for x, y in zip(xs[sl], ys[sl], strict=True)],
                    [(x, y, bottom) for x, y in zip(xs[sl], ys[sl], strict=True)],
                    numThreads=1, collisionFilterMask=SCENE_GROUP)
                bodies[sl] = [hh[0] for hh in hits]
                zs[sl] = [top + (bottom - top) * hh[2] for hh in hits]
            return bodies, zs

        body, zc = cast(cx, cy)
        cand = np.flatnonzero(np.isin(body, list(objects)))
        out = np.full(h * w, -1, dtype=np.int64)
        if cand.size:
            ang = np.linspace(0.0, 2.0 * np.pi, int(rim_points), endpoint=False)
            rx = (cx[cand, None] + rim_radius * np.cos(ang)).ravel()
            ry = (cy[cand, None] + rim_radius * np.sin(ang)).ravel()
            rb, rz = cast(rx, ry)
            rb, rz = rb.reshape(len(cand), -1), rz.reshape(len(cand), -1)
            same = (rb == body[cand, None]).all(axis=1)
            flat = (np.abs(rz - zc[cand, None]) <= flatness_tolerance).all(axis=1)
            ok = same & flat
            out[cand[ok]] = body[cand[ok]]
        return out.reshape(h, w)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.client.stepSimulation()
        self.physics_steps += n

    # ------------------------------------------------------------------ cameras
    @staticmethod
    def _pinhole_frame(client, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        k = camera.intrinsics
        view = opengl_view_matrix(camera.pose).flatten(order="F").tolist()
        proj = opengl_projection_matrix(k, camera.near, camera.far).flatten(order="F").tolist()
        _, _, rgba, depth, _ = client.getCameraImage(
            k.width, k.height, viewMatrix=view, projectionMatrix=proj, shadow=0,
            renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)
        return rgba, np.asarray(depth, dtype=np.float32).reshape(k.height, k.width)

    def _ortho_frame(self, client) -> tuple[np.ndarray, np.ndarray]:
        """Orthographic top-down frame of the workspace, one pixel per heightmap cell:
        ``(rgba [H, W, 4], depth buffer [H, W])``, row 0 at ``y_min``."""
        ws = self.workspace
        h, w = ws.shape
        (x0, x1), (y0, y1), (z0, _) = ws.bounds
        cx, cy = ws.center
        view = client.computeViewMatrix((cx, cy, self._ortho_eye_z), (cx, cy, z0), (0.0, 1.0, 0.0))
        # x, y: orthographic (w = 1). z: TinyRenderer derives its clip planes and the returned
        # depth from the z row as if it were a perspective matrix, so give it the z row of a
        # perspective [ORTHO_NEAR, ORTHO_FAR] frustum; the buffer then decodes with the
        # perspective formula to the true distance (checked against known heights in tests).
        n, f = ORTHO_NEAR, ORTHO_FAR
        proj = np.zeros((4, 4))
        proj[0, 0], proj[1, 1] = 2.0 / (x1 - x0), 2.0 / (y1 - y0)
        proj[2, 2], proj[2, 3] = -(f + n) / (f - n), -2.0 * f * n / (f - n)
        proj[3, 3] = 1.0
        _, _, rgba, depth, _ = client.getCameraImage(
            w, h, viewMatrix=view, projectionMatrix=proj.flatten(order="F").tolist(), shadow=0,
            renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[::-1]
        return rgba, np.asarray(depth, dtype=np.float32).reshape(h, w)[::-1]

    @property
    def _ortho_eye_z(self) -> float:
        return self.workspace.bounds[2][1] + 0.05

    def _frame(self, kind: str, camera: PinholeCamera | None):
        """A frame of the scene; with a transparent table, composite the table-only frame of
        this camera wherever nothing was drawn (TinyRenderer leaves depth 1 there)."""
        if kind == "pinhole":
            rgba, depth = self._pinhole_frame(self.client, camera)
        else:
            rgba, depth = self._ortho_frame(self.client)
        if self.table_visual:
            return rgba, depth
        key = (kind, camera)
        if key not in self._backgrounds:
            tmp = direct_client()
            try:
                self._create_table(tmp, visible=True)
                if kind == "pinhole":
                    self._backgrounds[key] = self._pinhole_frame(tmp, camera)
                else:
                    self._backgrounds[key] = self._ortho_frame(tmp)
            finally:
                tmp.disconnect()
        bg_rgba, bg_depth = self._backgrounds[key]
        empty = depth >= 1.0
        return np.where(empty[..., None], bg_rgba, rgba), np.where(empty, bg_depth, depth)

    def render_pinhole(self, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Render ``(rgb uint8 [h, w, 3], metric depth float32 [h, w])`` with TinyRenderer
        (depth 0 where nothing was hit, like a real sensor)."""
        rgba, depth = self._frame("pinhole", camera)
        metric = depth_buffer_to_metric(depth, camera.near, camera.far).astype(np.float32)
        metric[depth >= 1.0] = 0.0
        return np.ascontiguousarray(rgba[..., :3]), metric

    def pinhole_heightmaps(self, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole RGB-D frame projected into the heightmaps by
        :func:`~csar_torchrl.envs.heightmap.project_to_heightmap`."""
        rgb, depth = self.render_pinhole(camera)
        return project_to_heightmap(rgb, depth, camera, self.workspace)

    def orthographic_heightmaps(self) -> tuple[np.ndarray, np.ndarray]:
        """Render the heightmaps directly: an orthographic camera looking down the workspace,
        one image pixel per heightmap cell."""
        _, _, (z0, z1) = self.workspace.bounds
        rgba, depth = self._frame("ortho", None)
        dist = depth_buffer_to_metric(depth, ORTHO_NEAR, ORTHO_FAR)
        height = np.clip(self._ortho_eye_z - dist - z0, 0.0, z1 - z0)
        height = np.where(depth >= 1.0, 0.0, height).astype(np.float32)
        color = np.ascontiguousarray(rgba[..., :3].transpose(2, 0, 1))
        return color, np.ascontiguousarray(height[None])

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # noqa: BLE001 - already disconnected
            pass


def _prism_mesh(vertices, height: float) -> tuple[list, list]:
    """Closed triangle mesh of a convex polygon extruded from z=0 to ``height`` (the object's
    bottom-centre frame)."""
    n = len(vertices)
    bottom = [(x, y, 0.0) for x, y in vertices]
    top = [(x, y, height) for x, y in vertices]
    verts = bottom + top
    idx: list[int] = []
    for k in range(1, n - 1):
        idx += [0, k + 1, k]  # bottom, facing down
        idx += [n, n + k, n + k + 1]  # top, facing up
    for k in range(n):
        a, b = k, (k + 1) % n
        idx += [a, b, n + b, a, n + b, n + a]
    return [list(v) for v in verts], idx


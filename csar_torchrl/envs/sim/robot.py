"""The simulated UR5: inverse kinematics and motion, counted in physics steps.

Two motion modes share one interface:

- ``"physics"``: joint position control; every move is a joint-space trajectory at a bounded
  joint speed, tracked by stepping the physics; a move that has not converged after
  ``max_steps`` physics steps fails (never a wall-clock timeout).
- ``"kinematic"``: joint states are set directly along the path (no dynamics), for speed.

An attached object (see :mod:`csar_torchrl.envs.sim.suction`) follows the tool: by a fixed
constraint in physics mode, by re-posing it after every kinematic set in kinematic mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from csar_torchrl.envs.sim.ur5_urdf import JOINT_EFFORT, JOINT_LIMITS
from csar_torchrl.envs.sim.world import PyBulletWorld

__all__ = ["UR5", "MotionResult", "MOTION_MODES"]

MOTION_MODES = ("physics", "kinematic")


@dataclass
class MotionResult:
    reached: bool
    contact: bool = False
    steps: int = 0


class UR5:
    """A UR5 with a suction tool in a :class:`PyBulletWorld`.

    Args:
        world: the scene holding the robot.

    Keyword Args:
        motion: ``"physics"`` or ``"kinematic"``.
        joint_speed: joint speed of planned joint-space trajectories (rad/s; UR5 max 3.15).
        linear_speed: default tool speed of straight-line moves (m/s).
        settle_tolerance: largest joint error (rad) at which a move counts as arrived.
        max_steps: physics-step budget of one move (``physics`` mode).
        home_position: tool-tip position of the home pose, outside the camera's view of the
            workspace.
    """

    ARM_JOINTS = (0, 1, 2, 3, 4, 5)
    CUP_LINK = 6
    TIP_LINK = 7

    def __init__(
        self,
        world: PyBulletWorld,
        *,
        motion: str = "physics",
        joint_speed: float = 3.0,
        linear_speed: float = 0.5,
        settle_tolerance: float = 5e-3,
        max_steps: int = 1200,
        home_position: tuple[float, float, float] | None = None,
    ) -> None:
        if motion not in MOTION_MODES:
            raise ValueError(f"Unknown motion {motion!r}; choose 'physics' or 'kinematic'.")
        self.world = world
        self.motion = motion
        self.joint_speed = float(joint_speed)
        self.linear_speed = float(linear_speed)
        self.settle_tolerance = float(settle_tolerance)
        self.max_steps = int(max_steps)
        self.lower = [lo for lo, _ in JOINT_LIMITS]
        self.upper = [hi for _, hi in JOINT_LIMITS]
        self.ranges = [hi - lo for lo, hi in JOINT_LIMITS]
        # Elbow-up, wrist-down seed facing +x (the workspace side).
        self.rest = [0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0]
        ws = world.workspace
        (x0, _), (y0, _), (z0, _) = ws.bounds
        # Home: beside the workspace near the drop area, outside the camera's view of it.
        self.home_position = home_position or (x0 - 0.05, y0 - 0.15, z0 + 0.3)
        self.attached: int | None = None
        self._attach_offset = None  # (pos, orn) of object in tip frame (kinematic)
        self._constraint: int | None = None
        self.reset()

    @property
    def client(self):
        return self.world.client

    @property
    def robot_id(self) -> int:
        return self.world.robot_id

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Put the arm at home (call after :meth:`PyBulletWorld.build`)."""
        self.attached = None
        self._constraint = None
        self._set_joints(self.rest)
        start = self.ik(self.home_position, seed=self._seed_towards(self.home_position))
        self.home = start
        self._set_joints(self.home)
        self._hold(self.home)

    def _yaw(self, position) -> float:
        return math.atan2(position[1] - self.world.robot_base[1],
                          position[0] - self.world.robot_base[0])

    def _seed_towards(self, position) -> list[float]:
        """The elbow-up rest pose, panned towards ``position``. DH zero points the arm along -x,
        hence the +pi; pans stay on one branch around +pi/2 so moves never wind the base."""
        seed = list(self.rest)
        seed[0] = math.pi / 2 + _wrap(self._yaw(position) + math.pi - math.pi / 2)
        return seed

    def down(self, position) -> tuple[float, float, float, float]:
        """Tool pointing down, its yaw following the arm's pan (so wrist 3 barely turns; the cup
        is axisymmetric)."""
        return tuple(self.client.getQuaternionFromEuler((math.pi, 0.0, self._yaw(position))))

    def joints(self) -> list[float]:
        return [s[0] for s in self.client.getJointStates(self.robot_id, self.ARM_JOINTS)]

    def _set_joints(self, q) -> None:
        for j, v in zip(self.ARM_JOINTS, q, strict=True):
            self.client.resetJointState(self.robot_id, j, float(v), 0.0)

    def _hold(self, q) -> None:
        self.client.setJointMotorControlArray(
            self.robot_id, self.ARM_JOINTS, self.client.POSITION_CONTROL,
            targetPositions=list(q), forces=list(JOINT_EFFORT),
            positionGains=[0.3] * 6, velocityGains=[1.0] * 6,
        )

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.client.getLinkState(self.robot_id, self.TIP_LINK, computeForwardKinematics=True)
        return np.asarray(s[4]), np.asarray(s[5])

    # ------------------------------------------------------------------ IK
    def ik(self, position, *, orientation=None, seed=None, iterations: int = 4) -> list[float]:
        """Joint angles putting the tool tip at ``position`` with ``orientation``; iterates
        PyBullet's damped-least-squares IK from ``seed`` (default: the current joints)."""
        c, rid = self.client, self.robot_id
        saved = c.getJointStates(rid, self.ARM_JOINTS)
        q = list(seed) if seed is not None else [s[0] for s in saved]
        ref = list(q)
        orientation = self.down(position) if orientation is None else orientation
        for _ in range(iterations):
            self._set_joints(q)
            q = list(c.calculateInverseKinematics(
                rid, self.TIP_LINK, list(position), list(orientation),
                lowerLimits=self.lower, upperLimits=self.upper, jointRanges=self.ranges,
                restPoses=q, maxNumIterations=100, residualThreshold=1e-5,
            ))[:6]
            for j in (0, 3, 4, 5):  # same pose, nearest branch to the seed (limits are +-2pi)
                q[j] = ref[j] + _wrap(q[j] - ref[j])
            self._set_joints(q)
            pos, _ = self.tip_pose()
            if np.linalg.norm(pos - np.asarray(position)) < 5e-4:
                break
        for j, s in zip(self.ARM_JOINTS, saved, strict=True):
            c.resetJointState(rid, j, s[0], s[1])
        return q

    # ------------------------------------------------------------------ motion
    def _track(self, q_path: np.ndarray, *, stop_on_contact: bool) -> MotionResult:
        """Physics mode: one joint target per physics step along ``q_path`` [n, 6], then settle
        at its end; fails once ``max_steps`` physics steps are spent."""
        steps = 0
        for q in q_path:
            self._hold(q)
            self.world.step()
            steps += 1
            if stop_on_contact and self._cup_contact():
                self._hold(self.joints())
                return MotionResult(True, True, steps)
            if steps >= self.max_steps:
                return MotionResult(False, False, steps)
        q_end = q_path[-1]
        while steps < self.max_steps:
            if np.abs(np.asarray(self.joints()) - q_end).max() < self.settle_tolerance:
                return MotionResult(True, False, steps)
            self.world.step()
            steps += 1
            if stop_on_contact and self._cup_contact():
                self._hold(self.joints())
                return MotionResult(True, True, steps)
        return MotionResult(False, False, steps)

    def move_joints(self, q_target, *, stop_on_contact: bool = False) -> MotionResult:
        """Joint-space move to ``q_target`` at ``joint_speed`` (the slowest joint sets the
        duration)."""
        q_target = np.asarray(q_target, dtype=np.float64)
        if self.motion == "kinematic":
            self._set_joints(q_target)
            self._drag_attached()
            return MotionResult(True, self._cup_contact() if stop_on_contact else False, 0)
        q0 = np.asarray(self.joints())
        n = max(1, int(math.ceil(np.abs(q_target - q0).max()
                                 / (self.joint_speed * self.world.time_step))))
        path = q0 + (q_target - q0) * (np.arange(1, n + 1)[:, None] / n)
        return self._track(path, stop_on_contact=stop_on_contact)

    def move_linear(self, target, *, speed: float | None = None,
                    stop_on_contact: bool = False) -> MotionResult:
        """Straight tool-tip line to ``target`` (tool pointing down) at ``speed`` m/s: IK every
        centimetre, joint interpolation in between."""
        start, _ = self.tip_pose()
        target = np.asarray(target, dtype=np.float64)
        dist = float(np.linalg.norm(target - start))
        if self.motion == "kinematic":
            return self.move_joints(self.ik(target), stop_on_contact=stop_on_contact)
        speed = speed or self.linear_speed
        n_way = max(1, int(math.ceil(dist / 0.01)))
        q = self.joints()
        knots = [np.asarray(q)]
        for k in range(1, n_way + 1):
            q = self.ik(start + (target - start) * (k / n_way), seed=q, iterations=2)
            knots.append(np.asarray(q))
        n = max(1, int(math.ceil(dist / (speed * self.world.time_step))))
        s = np.arange(1, n + 1) / n * n_way
        k = np.minimum(s.astype(int), n_way - 1)
        frac = (s - k)[:, None]
        knots = np.stack(knots)
        path = knots[k] + (knots[k + 1] - knots[k]) * frac
        return self._track(path, stop_on_contact=stop_on_contact)

    def move_to(self, position) -> MotionResult:
        """Joint-space move to a tool-tip ``position`` (tool pointing down)."""
        return self.move_joints(self.ik(position, seed=self._seed_towards(position)))

    def go_home(self) -> MotionResult:
        return self.move_joints(self.home)

    # ------------------------------------------------------------------ contacts / attach
    def _cup_contact(self) -> bool:
        pts = self.client.getContactPoints(bodyA=self.robot_id, linkIndexA=self.CUP_LINK)
        return len(pts) > 0

    def attach(self, body: int) -> None:
        """Hold ``body`` rigidly at its current pose relative to the tool tip."""
        c = self.client
        tip_pos, tip_orn = self.tip_pose()
        obj_pos, obj_orn = c.getBasePositionAndOrientation(body)
        inv_pos, inv_orn = c.invertTransform(tip_pos.tolist(), tip_orn.tolist())
        rel_pos, rel_orn = c.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        self.attached = body
        self._attach_offset = (rel_pos, rel_orn)
        if self.motion == "physics":
            self._constraint = c.createConstraint(
                self.robot_id, self.TIP_LINK, body, -1, c.JOINT_FIXED, (0, 0, 0),
                parentFramePosition=rel_pos, childFramePosition=(0, 0, 0),
                parentFrameOrientation=rel_orn,
            )
            c.changeConstraint(self._constraint, maxForce=200.0)

    def release(self) -> None:
        if self._constraint is not None:
            self.client.removeConstraint(self._constraint)
        self._constraint = None
        self.attached = None
        self._attach_offset = None

    def _drag_attached(self) -> None:
        if self.attached is None or self._attach_offset is None:
            return
        c = self.client
        tip_pos, tip_orn = self.tip_pose()
        pos, orn = c.multiplyTransforms(tip_pos.tolist(), tip_orn.tolist(), *self._attach_offset)
        c.resetBasePositionAndOrientation(self.attached, pos, orn)
        c.resetBaseVelocity(self.attached, (0, 0, 0), (0, 0, 0))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi

"""A kinematic UR5: an :class:`ArmDriver` that moves instantly and exactly.

It is the arm of the simulated hardware (the PyBullet world only needs the TCP pose), the arm of
dry runs without a robot, and the reference fake in tests. Protective stops can be injected
(:meth:`KinematicArm.trigger_protective_stop`) or raised by a ``contact_check`` hook that sees
every linear move before it completes.
"""

from __future__ import annotations

import math

import numpy as np

from csar_torchrl.envs.real.interfaces import (
    ArmDriver,
    ArmMotionError,
    ArmStatus,
    ProtectiveStopError,
    SafetyMode,
)
from csar_torchrl.envs.real.se3 import (
    matrix_to_pose,
    pose_to_matrix,
    top_down_pose,
    ur5_forward_kinematics,
    ur5_inverse_kinematics,
)

#: an elbow-up configuration with the tool pointing down in front of the robot (+x)
HOME_Q_SEED = (math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


class KinematicArm(ArmDriver):
    """An ideal UR5 (standard DH) that reaches every commanded target at once.

    Keyword Args:
        home_pose: the initial TCP pose (default: top-down at ``(0.5, 0.0, 0.3)``).
        tcp_offset: TCP in the flange frame (UR pose).
        contact_check: ``f(start_pose, target_pose) -> target_pose`` called on each linear move;
            it may shorten the move (contact) or raise :class:`ProtectiveStopError`.

    Examples:
        >>> arm = KinematicArm()
        >>> arm.move_linear([0.5, 0.1, 0.2, np.pi, 0, 0], speed=0.2, acceleration=0.5)
        >>> np.round(arm.get_tcp_pose()[:3], 6).tolist()
        [0.5, 0.1, 0.2]
    """

    def __init__(self, *, home_pose=None, tcp_offset=(0, 0, 0, 0, 0, 0), contact_check=None):
        self.T_flange_tcp = pose_to_matrix(np.asarray(tcp_offset, dtype=np.float64))
        self.home_pose = np.asarray(
            home_pose if home_pose is not None else top_down_pose(0.5, 0.0, 0.3), np.float64
        )
        q, ok = ur5_inverse_kinematics(
            pose_to_matrix(self.home_pose), np.asarray(HOME_Q_SEED), T_flange_tcp=self.T_flange_tcp
        )
        if not ok:
            raise ValueError(f"KinematicArm: home pose {self.home_pose.tolist()} is unreachable.")
        self.home_q = q
        self._q: np.ndarray | None = q.copy()
        self._pose = self.home_pose.copy()
        self._pstop = False
        self.contact_check = contact_check
        self.motion_time = 0.0  # seconds a real arm would have spent moving
        self.n_moves = 0
        self.n_protective_stops = 0

    def _duration(self, dist, speed, acc):
        if dist <= speed * speed / acc:
            return 2.0 * math.sqrt(max(dist, 0.0) / acc)
        return dist / speed + speed / acc

    def move_linear(self, pose, *, speed, acceleration, timeout=None) -> None:
        if self._pstop:
            raise ProtectiveStopError("move_linear: the arm is protective-stopped.")
        target = np.asarray(pose, dtype=np.float64).copy()
        if self.contact_check is not None:
            try:
                target = np.asarray(self.contact_check(self._pose.copy(), target), np.float64)
            except ProtectiveStopError:
                self.trigger_protective_stop()
                raise
        dist = float(np.linalg.norm(target[:3] - self._pose[:3]))
        t = self._duration(dist, float(speed), float(acceleration))
        if timeout is not None and t > timeout:
            raise ArmMotionError(f"move_linear would take {t:.2f} s > timeout {timeout} s.")
        self.motion_time += t
        self.n_moves += 1
        self._pose = target
        self._q = None  # solved lazily

    def move_joint(self, q, *, speed, acceleration, timeout=None) -> None:
        if self._pstop:
            raise ProtectiveStopError("move_joint: the arm is protective-stopped.")
        q = np.asarray(q, dtype=np.float64).copy()
        q0 = self.get_joint_positions()
        t = self._duration(float(np.max(np.abs(q - q0))), float(speed), float(acceleration))
        if timeout is not None and t > timeout:
            raise ArmMotionError(f"move_joint would take {t:.2f} s > timeout {timeout} s.")
        self.motion_time += t
        self.n_moves += 1
        self._q = q
        self._pose = matrix_to_pose(ur5_forward_kinematics(q) @ self.T_flange_tcp)

    def get_tcp_pose(self) -> np.ndarray:
        return self._pose.copy()

    def get_tcp_offset(self) -> np.ndarray:
        """The TCP in the flange frame (as built with ``tcp_offset``)."""
        return matrix_to_pose(self.T_flange_tcp)

    def get_joint_positions(self) -> np.ndarray:
        if self._q is None:
            seed = self.home_q
            q, ok = ur5_inverse_kinematics(pose_to_matrix(self._pose), seed,
                                           T_flange_tcp=self.T_flange_tcp)
            self._q = q if ok else seed.copy()
        return self._q.copy()

    def get_status(self) -> ArmStatus:
        return ArmStatus(
            tcp_pose=self.get_tcp_pose(),
            joint_positions=self.get_joint_positions(),
            safety_mode=int(SafetyMode.PROTECTIVE_STOP if self._pstop else SafetyMode.NORMAL),
            protective_stopped=self._pstop,
        )

    def is_protective_stopped(self) -> bool:
        return self._pstop

    def trigger_protective_stop(self) -> None:
        """Enter a protective stop (as a collision would)."""
        self._pstop = True
        self.n_protective_stops += 1

    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        self._pstop = False
        return True

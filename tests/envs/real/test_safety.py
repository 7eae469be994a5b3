"""SafetyLayer: unsafe commands raise and never reach the arm; a 12,000-command fuzz."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from csar_torchrl.envs.real.interfaces import ArmDriver, ArmStatus
from csar_torchrl.envs.real.kinematic_arm import KinematicArm
from csar_torchrl.envs.real.safety import SafetyLayer, SafetyLimits, UnsafeCommandError
from csar_torchrl.envs.real.transforms import (
    pose_to_matrix,
    ur5_forward_kinematics,
    ur5_inverse_kinematics,
)

LIMITS = SafetyLimits()
TOP = [math.pi, 0.0, 0.0]


class RecordingArm(ArmDriver):
    """Fake arm: records every command it receives; joint moves follow the UR5 FK exactly."""

    def __init__(self, q0):
        self.q = np.asarray(q0, dtype=np.float64)
        self.pose = None
        self.received = []

    def move_linear(self, pose, *, speed, acceleration, timeout=None):
        self.received.append(("L", np.array(pose, dtype=np.float64), speed, acceleration, timeout,
                              None))
        self.pose = np.array(pose, dtype=np.float64)

    def move_joint(self, q, *, speed, acceleration, timeout=None):
        self.received.append(("J", np.array(q, dtype=np.float64), speed, acceleration, timeout,
                              self.q.copy()))
        self.q = np.array(q, dtype=np.float64)
        self.pose = None

    def get_tcp_pose(self):
        if self.pose is not None:
            return self.pose.copy()
        T = ur5_forward_kinematics(self.q)
        rv, _ = cv2.Rodrigues(T[:3, :3])
        return np.concatenate([T[:3, 3], rv.ravel()])

    def get_joint_positions(self):
        return self.q.copy()

    def get_status(self):
        return ArmStatus(self.get_tcp_pose(), self.q.copy())

    def recover_from_protective_stop(self, *, timeout=30.0):
        return True


def _independent_check(cmd, limits: SafetyLimits):
    """Re-check a received command with independent code (cv2.Rodrigues, dense path)."""
    kind, target, speed, acc, timeout, q_start = cmd
    lo = np.asarray(limits.workspace_min) + limits.margin
    lo[2] = max(lo[2], limits.table_z + limits.min_height_above_table)
    hi = np.asarray(limits.workspace_max) - limits.margin
    assert np.all(np.isfinite(target)) and target.shape == (6,)
    assert timeout is not None and 0 < timeout <= limits.max_move_time
    R_ref, _ = cv2.Rodrigues(np.asarray(limits.top_down_rotvec, dtype=np.float64))
    if kind == "L":
        assert 0 < speed <= limits.max_linear_speed and 0 < acc <= limits.max_linear_acceleration
        p, (R, _) = target[:3], cv2.Rodrigues(target[3:])
    else:
        assert 0 < speed <= limits.max_joint_speed and 0 < acc <= limits.max_joint_acceleration
        assert np.all(target >= np.asarray(limits.joint_min))
        assert np.all(target <= np.asarray(limits.joint_max))
        T = ur5_forward_kinematics(target)
        p, R = T[:3, 3], T[:3, :3]
        # the continuous joint path (dense) never leaves the workspace box once inside it
        s = np.linspace(0, 1, 400)[:, None]
        path = ur5_forward_kinematics(q_start + s * (target - q_start))[:, :3, 3]
        ws_lo, ws_hi = np.asarray(limits.workspace_min), np.asarray(limits.workspace_max)
        ws_lo[2] = max(ws_lo[2], limits.table_z)
        inside = np.all((path >= ws_lo - 1e-9) & (path <= ws_hi + 1e-9), axis=1)
        first = int(np.argmax(inside))
        assert inside.any() and inside[first:].all()
    assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12), p
    angle = np.degrees(np.arccos(np.clip((np.trace(R_ref.T @ R) - 1) / 2, -1, 1)))
    assert angle <= math.degrees(limits.orientation_tolerance) + 1e-9


def _random_pose(rng):
    kind = rng.integers(0, 8) % 6
    lo, hi = np.asarray(LIMITS.workspace_min), np.asarray(LIMITS.workspace_max)
    p = rng.uniform(lo - 0.15, hi + 0.15)
    if kind == 0:  # mostly-inside, top-down: many should pass
        p = rng.uniform(lo + 0.005, hi - 0.005)
        rv = np.asarray(TOP) + rng.normal(0, 0.02, 3)
    elif kind == 1:  # arbitrary orientation
        rv = rng.uniform(-math.pi, math.pi, 3)
    elif kind == 2:  # garbage values
        bad = [np.array([np.nan] * 6), np.array([np.inf, 0, 0, 0, 0, 0]), np.zeros(5), "pose",
               None, np.ones((2, 3))]
        return bad[rng.integers(len(bad))]
    elif kind == 3:  # near the table
        p[2] = rng.uniform(-0.05, 0.03)
        rv = np.asarray(TOP) + rng.normal(0, 0.01, 3)
    else:
        rv = np.asarray(TOP) + rng.normal(0, 0.05, 3)
    return np.concatenate([p, rv])


def _random_gain(rng, cap):
    r = rng.random()
    if r < 0.05:
        bad = [0.0, -1.0, np.nan, np.inf, "fast"]
        return bad[rng.integers(len(bad))]
    if r < 0.8:
        return float(rng.uniform(0.0, cap))
    return float(rng.uniform(cap, 2.0 * cap))


def test_fuzz_no_unsafe_command_reaches_the_arm():
    rng = np.random.default_rng(0)
    # phase 1: 10,000 linear actions/poses (the env's path)
    arm = RecordingArm(np.array([math.pi, -1.3, 1.6, -1.87, -1.57, 0.0]))
    arm.pose = np.array([0.5, 0.0, 0.3] + TOP)
    safe = SafetyLayer(arm, limits=LIMITS)
    refused = 0
    for _ in range(10_000):
        pose = _random_pose(rng)
        try:
            safe.move_linear(pose, speed=_random_gain(rng, LIMITS.max_linear_speed),
                             acceleration=_random_gain(rng, LIMITS.max_linear_acceleration),
                             timeout=[None, 5.0, 100.0, -1.0][rng.integers(4)])
        except UnsafeCommandError:
            refused += 1
    n_linear = len(arm.received)
    # phase 2: 2,000 joint moves with random joint-space steps
    home = KinematicArm()
    arm.q, arm.pose = home.home_q.copy(), None
    lo, hi = np.asarray(LIMITS.workspace_min), np.asarray(LIMITS.workspace_max)
    pool = []  # joint targets: IK of random top-down poses in and around the box
    for _ in range(80):
        target = np.concatenate([rng.uniform(lo - 0.1, hi + 0.1), TOP])
        pool.append(ur5_inverse_kinematics(pose_to_matrix(target), home.home_q,
                                           iterations=30)[0])
    for _ in range(2_000):
        r = rng.random()
        q = pool[rng.integers(len(pool))].copy()
        if r < 0.3:  # perturbed joints: wrong orientation and wild paths
            q = q + rng.normal(0, 0.3, 6)
        elif r < 0.35:
            q = rng.uniform(-8, 8, 6)
        try:
            safe.move_joint(q, speed=_random_gain(rng, LIMITS.max_joint_speed),
                            acceleration=_random_gain(rng, LIMITS.max_joint_acceleration))
        except UnsafeCommandError:
            refused += 1
    n_joint = len(arm.received) - n_linear
    for cmd in arm.received:
        _independent_check(cmd, LIMITS)
    # the fuzz exercised both outcomes
    assert n_linear > 1000 and refused > 3000
    assert n_joint > 20, n_joint
    assert safe.n_sent == len(arm.received) and safe.n_refused == refused


@pytest.mark.parametrize(
    "pose, kwargs, fragment",
    [
        ([0.5, 0.0, -0.01] + TOP, {}, "below the minimum"),
        ([0.9, 0.0, 0.2] + TOP, {}, "outside the workspace box"),
        ([0.5, 0.0, 0.2, 0.0, 0.0, 0.0], {}, "top-down"),
        ([0.5, 0.0, 0.2] + TOP, {"speed": 3.0}, "max_linear_speed"),
        ([0.5, 0.0, 0.2] + TOP, {"acceleration": 9.0}, "max_linear_acceleration"),
        ([0.5, np.nan, 0.2] + TOP, {}, "NaN"),
    ],
)
def test_unsafe_command_names_the_limit_and_is_not_sent(pose, kwargs, fragment):
    arm = KinematicArm()
    safe = SafetyLayer(arm)
    before = arm.n_moves
    args = {"speed": 0.2, "acceleration": 0.5, **kwargs}
    with pytest.raises(UnsafeCommandError, match=fragment):
        safe.move_linear(pose, **args)
    assert arm.n_moves == before


def test_dry_run_logs_instead_of_sending():
    arm = KinematicArm()
    safe = SafetyLayer(arm, dry_run=True)
    safe.move_linear([0.45, 0.05, 0.1] + TOP, speed=0.2, acceleration=0.5)
    assert arm.n_moves == 0 and len(safe.command_log) == 1
    assert safe.command_log[0].kind == "move_linear"
    with pytest.raises(UnsafeCommandError):  # still checked in dry run
        safe.move_linear([0.45, 0.05, -0.1] + TOP, speed=0.2, acceleration=0.5)


def test_timeout_is_capped_and_slow_moves_refused():
    arm = RecordingArm(np.zeros(6))
    arm.pose = np.array([0.3, -0.25, 0.05] + TOP)
    limits = SafetyLimits(max_move_time=2.0)
    safe = SafetyLayer(arm, limits=limits)
    safe.move_linear([0.31, -0.25, 0.05] + TOP, speed=0.2, acceleration=0.5, timeout=60.0)
    assert arm.received[-1][4] == 2.0
    with pytest.raises(UnsafeCommandError, match="max_move_time"):
        safe.move_linear([0.65, 0.25, 0.5] + TOP, speed=0.01, acceleration=0.5)


def test_cannot_double_wrap_or_wrap_non_driver():
    safe = SafetyLayer(KinematicArm())
    with pytest.raises(ValueError, match="already wrapped"):
        SafetyLayer(safe)
    with pytest.raises(ValueError, match="ArmDriver"):
        SafetyLayer(object())

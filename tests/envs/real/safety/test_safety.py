"""SafetyLayer: unsafe commands raise and never reach the arm; it fails closed on anything it
cannot verify (non-finite limits, overflowing rotation vectors, NaN pose reads, unknown or changed
TCP, inputs that raise or lie); joint paths keep the tool top-down all the way; a 6,000-command
fuzz; SafetyGripper; the calibration CLI's limit validation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from csar_torchrl.envs.real.drivers.kinematic_arm import KinematicArm
from csar_torchrl.envs.real.interfaces import ArmDriver, ArmStatus, GripperDriver
from csar_torchrl.envs.real.safety import (
    SafetyGripper,
    SafetyLayer,
    SafetyLimits,
    UnsafeCommandError,
)
from csar_torchrl.envs.real.se3 import (
    pose_to_matrix,
    ur5_forward_kinematics,
    ur5_inverse_kinematics,
)
from tests.envs.real.hostile_inputs import (
    LyingArray,
    LyingFloat,
    LyingList,
    RaisingArray,
    RaisingFloat,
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

    def get_tcp_offset(self):
        return np.zeros(6)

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
        # ... and keeps the tool within the tolerance of top-down all the way (dense)
        s = np.linspace(0, 1, 2000)[:, None]
        R_path = ur5_forward_kinematics(q_start + s * (target - q_start))[:, :3, :3]
        cos = (np.einsum("ij,nij->n", R_ref, R_path) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= math.degrees(
            limits.orientation_tolerance) + 1e-9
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
    # phase 1: 5,000 linear actions/poses (the env's path)
    arm = RecordingArm(np.array([math.pi, -1.3, 1.6, -1.87, -1.57, 0.0]))
    arm.pose = np.array([0.5, 0.0, 0.3] + TOP)
    safe = SafetyLayer(arm, limits=LIMITS)
    refused = 0
    for _ in range(5_000):
        pose = _random_pose(rng)
        try:
            safe.move_linear(pose, speed=_random_gain(rng, LIMITS.max_linear_speed),
                             acceleration=_random_gain(rng, LIMITS.max_linear_acceleration),
                             timeout=[None, 5.0, 100.0, -1.0][rng.integers(4)])
        except UnsafeCommandError:
            refused += 1
    n_linear = len(arm.received)
    # phase 2: 1,000 joint moves with random joint-space steps
    home = KinematicArm()
    arm.q, arm.pose = home.home_q.copy(), None
    lo, hi = np.asarray(LIMITS.workspace_min), np.asarray(LIMITS.workspace_max)
    pool = []  # joint targets: IK of random top-down poses in and around the box
    for _ in range(80):
        target = np.concatenate([rng.uniform(lo - 0.1, hi + 0.1), TOP])
        pool.append(ur5_inverse_kinematics(pose_to_matrix(target), home.home_q,
                                           iterations=30)[0])
    for _ in range(1_000):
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
    assert n_linear > 500 and refused > 1500, (n_linear, refused)
    assert n_joint > 10, n_joint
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


# ---------------------------------------------------------------------- fails closed
NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "field, value",
    [
        ("margin", NAN), ("margin", INF), ("margin", -0.01),
        ("workspace_min", (0.2, NAN, 0.0)), ("workspace_max", (0.7, 0.3, INF)),
        ("workspace_min", (0.2, -0.3)),
        ("table_z", NAN), ("min_height_above_table", NAN), ("min_height_above_table", INF),
        ("top_down_rotvec", (INF, 0.0, 0.0)),
        ("orientation_tolerance", NAN), ("orientation_tolerance", 0.0),
        ("orientation_tolerance", 4.0),
        ("max_linear_speed", NAN), ("max_linear_speed", INF), ("max_linear_speed", -0.1),
        ("max_linear_speed", 10.0), ("max_linear_acceleration", NAN),
        ("max_joint_speed", INF), ("max_joint_acceleration", NAN),
        ("joint_min", (NAN,) * 6), ("joint_max", (100.0,) * 6),
        ("max_move_time", INF), ("max_move_time", NAN), ("default_timeout", NAN),
        ("tcp_offset", (0, 0, NAN, 0, 0, 0)), ("tcp_offset", (0, 0, 5.0, 0, 0, 0)),
        ("joint_path_samples", 0), ("joint_path_samples", 2.5),
        ("max_gripper_timeout", NAN), ("max_linear_speed", True),
    ],
)
def test_limits_refuse_non_finite_or_insane_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"SafetyLimits\.{field}"):
        SafetyLimits(**{field: value})


def test_nan_limits_cannot_switch_a_check_off():
    # the example: margin=nan made the box check pass z = -1 m
    with pytest.raises(ValueError, match="margin"):
        SafetyLayer(KinematicArm(), limits=SafetyLimits(margin=NAN))
    with pytest.raises(ValueError, match="min_height_above_table"):
        LIMITS.with_(min_height_above_table=NAN)


@pytest.mark.parametrize(
    "rotvec",
    [[1e308, 1e308, 1e308], [1e200, 0.0, 0.0], [3 * math.pi, 0.0, 0.0], [-1e308, 5e-324, 0.0]],
)
def test_rotation_vectors_longer_than_two_pi_are_refused(rotvec):
    arm = RecordingArm(np.zeros(6))
    arm.pose = np.array([0.5, 0.0, 0.3] + TOP)
    safe = SafetyLayer(arm)
    with pytest.raises(UnsafeCommandError, match="2\\*pi"):
        safe.move_linear([0.5, 0.0, 0.2, *rotvec], speed=0.2, acceleration=0.5)
    assert arm.received == []
    # a denormal deviation from top-down is a valid, finite, tiny rotation: accepted
    safe.move_linear([0.5, 0.0, 0.2, math.pi, 5e-324, 0.0], speed=0.2, acceleration=0.5)
    assert len(arm.received) == 1


class FlakyReadArm(RecordingArm):
    """Pose reads follow a script: 'nan', 'inf', 'raise' or 'ok' per call (then 'ok')."""

    def __init__(self, script):
        super().__init__(np.zeros(6))
        self.pose = np.array([0.3, -0.25, 0.05] + TOP)
        self.script = list(script)
        self.reads = 0

    def get_tcp_pose(self):
        self.reads += 1
        step = self.script.pop(0) if self.script else "ok"
        if step == "raise":
            raise RuntimeError("RTDE receive timed out")
        if step in ("nan", "inf"):
            return np.full(6, float(step))
        return super().get_tcp_pose()


SLOW_LONG = dict(pose=[0.65, 0.25, 0.5] + TOP, speed=0.01, acceleration=0.5)  # ~80 s


@pytest.mark.parametrize("script", [["nan", "nan"], ["raise", "raise"], ["inf", "raise"]])
def test_a_pose_read_that_stays_unknown_refuses_the_move(script):
    arm = FlakyReadArm(script)
    safe = SafetyLayer(arm)
    with pytest.raises(UnsafeCommandError, match="cannot read the current TCP pose"):
        safe.move_linear(SLOW_LONG["pose"], speed=0.2, acceleration=0.5)
    assert arm.received == [] and arm.reads == 2


@pytest.mark.parametrize("first", ["nan", "raise"])
def test_a_bad_pose_read_is_read_again_and_the_duration_still_checked(first):
    arm = FlakyReadArm([first])
    safe = SafetyLayer(arm)
    with pytest.raises(UnsafeCommandError, match="max_move_time"):  # never skipped
        safe.move_linear(**SLOW_LONG)
    assert arm.received == []
    arm.script = [first]
    safe.move_linear([0.31, -0.25, 0.05] + TOP, speed=0.2, acceleration=0.5)
    assert len(arm.received) == 1 and arm.reads == 4


def _flange_top_down_q(z_flange: float) -> np.ndarray:
    """Joint angles with the *flange* top-down at (0.45, 0, z_flange)."""
    q, ok = ur5_inverse_kinematics(pose_to_matrix([0.45, 0.0, z_flange] + TOP),
                                   KinematicArm().home_q)
    assert ok
    return q


def test_joint_moves_are_checked_at_the_arms_real_tcp():
    cup = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)  # EPick + cup: TCP 15 cm beyond the flange
    q = _flange_top_down_q(0.07)  # flange 7 cm above the table: the cup tip 8 cm into it
    arm = KinematicArm(tcp_offset=cup)
    safe = SafetyLayer(arm)
    assert np.allclose(safe.tcp_offset, cup)
    assert safe.tcp_from_joints(q)[2, 3] == pytest.approx(-0.08, abs=1e-6)
    with pytest.raises(UnsafeCommandError, match="below the minimum"):
        safe.move_joint(q, speed=0.5, acceleration=0.5)
    assert arm.n_moves == 0
    # the same joint target is fine for an arm whose TCP is the flange
    bare = KinematicArm()
    SafetyLayer(bare).move_joint(q, speed=0.5, acceleration=0.5)
    assert bare.n_moves == 1


def test_tcp_offset_unknown_conflicting_or_changed_is_refused():
    q = _flange_top_down_q(0.25)
    arm = RecordingArm(KinematicArm().home_q)
    arm.get_tcp_offset = lambda: None  # a driver that cannot report its TCP
    with pytest.raises(UnsafeCommandError, match="TCP offset of RecordingArm is unknown"):
        SafetyLayer(arm).move_joint(q, speed=0.5, acceleration=0.5)
    told = SafetyLayer(arm, limits=SafetyLimits(tcp_offset=(0, 0, 0, 0, 0, 0)))
    told.move_joint(q, speed=0.5, acceleration=0.5)
    assert len(arm.received) == 1
    # SafetyLimits.tcp_offset that disagrees with the arm's: refuses to start
    cup_arm = KinematicArm(tcp_offset=(0, 0, 0.15, 0, 0, 0))
    with pytest.raises(ValueError, match="disagrees with the TCP the arm reports"):
        SafetyLayer(cup_arm, limits=SafetyLimits(tcp_offset=(0, 0, 0.10, 0, 0, 0)))
    # the arm loses its TCP (script re-upload without setTcp): every move refused
    safe = SafetyLayer(cup_arm)
    safe.move_linear([0.45, 0.0, 0.2] + TOP, speed=0.2, acceleration=0.5)
    cup_arm.T_flange_tcp = np.eye(4)
    with pytest.raises(UnsafeCommandError, match="TCP offset changed"):
        safe.move_linear([0.45, 0.0, 0.25] + TOP, speed=0.2, acceleration=0.5)
    assert cup_arm.n_moves == 1


@pytest.mark.parametrize(
    "kwargs",
    [{"speed": "0.2"}, {"speed": True}, {"acceleration": np.array([0.5])},
     {"speed": complex(0.2, 0.0)}, {"pose": ["0.5", "0", "0.2", "3.14159", "0", "0"]},
     {"pose": np.array([0.5, 0.0, 0.2, math.pi, 0.0, 0.0], dtype=object)},
     {"timeout": NAN}, {"timeout": INF}, {"speed": 5e-324}],
)
def test_commands_must_be_real_finite_numbers(kwargs):
    arm = RecordingArm(np.zeros(6))
    arm.pose = np.array([0.5, 0.0, 0.3] + TOP)
    safe = SafetyLayer(arm)
    args = {"pose": [0.5, 0.0, 0.2] + TOP, "speed": 0.2, "acceleration": 0.5, **kwargs}
    pose = args.pop("pose")
    with pytest.raises(UnsafeCommandError):
        safe.move_linear(pose, **args)
    assert arm.received == []


def test_dry_run_cannot_be_switched_off_and_a_dry_view_sends_nothing():
    arm = KinematicArm()
    safe = SafetyLayer(arm, dry_run=True)
    with pytest.raises(AttributeError):
        safe.dry_run = False
    with pytest.raises(AttributeError):
        safe.limits = SafetyLimits(margin=0.0)
    live = SafetyLayer(KinematicArm())
    view = live.as_dry_run()
    view.move_linear([0.45, 0.05, 0.1] + TOP, speed=0.2, acceleration=0.5)
    assert view.dry_run and not live.dry_run and len(view.command_log) == 1
    assert view.limits is live.limits and live.command_log == []
    with pytest.raises(UnsafeCommandError):
        view.move_linear([0.45, 0.05, -0.1] + TOP, speed=0.2, acceleration=0.5)


class CountingGripper(GripperDriver):
    def __init__(self):
        self.calls = []

    def activate(self, *, timeout=5.0):
        self.calls.append(("activate", timeout))

    def grip(self, *, timeout=2.0):
        self.calls.append(("grip", timeout))
        return True

    def release(self, *, timeout=2.0):
        self.calls.append(("release", timeout))

    def object_detected(self):
        return True


@pytest.mark.parametrize("timeout", [NAN, INF, -1.0, 0.0, 1e308, "2", None])
def test_gripper_timeouts_are_checked(timeout):
    raw = CountingGripper()
    g = SafetyGripper(raw)
    for fn in (g.activate, g.grip, g.release):
        with pytest.raises(UnsafeCommandError, match="timeout"):
            fn(timeout=timeout)
    assert raw.calls == [] and g.n_refused == 3
    assert g.grip(timeout=1.5) is True and raw.calls == [("grip", 1.5)]


def test_dry_run_gripper_never_touches_the_gripper():
    raw = CountingGripper()
    g = SafetyGripper(raw, dry_run=True)
    g.activate()
    assert g.grip() is False and not g.object_detected()
    g.release()
    assert raw.calls == [] and [c[0] for c in g.command_log] == ["activate", "grip", "release"]
    with pytest.raises(AttributeError):
        g.dry_run = False


@pytest.mark.parametrize("tilt", ["nan", "inf", "-5", "0", "120"])
def test_calibrate_cli_rejects_a_bad_max_tilt_before_connecting(tilt, tmp_path, monkeypatch,
                                                                capsys):
    import csar_torchrl.envs.real.drivers.ur_arm as ur_arm
    from csar_torchrl.envs.real.tools.calibrate_cli import main

    def no_connect(*args, **kwargs):
        raise AssertionError("csar-calibrate connected to the robot with a bad --max-tilt-deg")

    monkeypatch.setattr(ur_arm, "URRTDEArm", no_connect)
    poses = tmp_path / "poses.json"
    poses.write_text("[" + ", ".join(["[0.4, 0.0, 0.3, 3.14159, 0.0, 0.0]"] * 3) + "]")
    with pytest.raises(SystemExit) as exc:
        main(["hand-eye", "--robot-ip", "192.0.2.1", "--poses", str(poses), "--dry-run",
              "--max-tilt-deg", tilt])
    assert exc.value.code == 2
    assert "--max-tilt-deg must be a finite number in (0, 90]" in capsys.readouterr().err


# ---------------------------------------------------------------------- joint paths: the tool
def _tilt_deg(R: np.ndarray) -> float:
    """The tool's angle (degrees) from top-down, by OpenCV's Rodrigues."""
    R_ref, _ = cv2.Rodrigues(np.asarray(TOP))
    rv, _ = cv2.Rodrigues(R_ref.T @ R)
    return math.degrees(float(np.linalg.norm(rv)))


@pytest.mark.parametrize("turn", [2 * math.pi, 2 * math.pi - 0.04])
def test_a_joint_path_that_tilts_the_tool_part_way_is_refused(turn):
    # wrist 3 turned (almost) a full turn: the target TCP is where it was and top-down (within
    # 2.3 degrees), but on the way the tool spins about its axis, 180 degrees off half-way
    home = KinematicArm().home_q
    target = home.copy()
    target[5] += turn
    assert _tilt_deg(ur5_forward_kinematics(target)[:3, :3]) <= 3.0
    assert _tilt_deg(ur5_forward_kinematics(home + 0.5 * (target - home))[:3, :3]) > 170.0
    arm = RecordingArm(home)
    safe = SafetyLayer(arm)
    with pytest.raises(UnsafeCommandError, match="joint path tilts the tool"):
        safe.move_joint(target, speed=1.0, acceleration=1.0)
    assert arm.received == [] and safe.n_refused == 1
    # a small wrist turn stays within the tolerance all the way: accepted
    small = home.copy()
    small[5] += 0.04
    safe.move_joint(small, speed=1.0, acceleration=1.0)
    assert len(arm.received) == 1


def test_a_joint_move_from_a_tilted_tool_is_refused():
    home = KinematicArm().home_q
    start = home.copy()
    start[4] += 0.1  # wrist 2: the tool 5.7 degrees off top-down, the TCP still in the box
    arm = RecordingArm(start)
    safe = SafetyLayer(arm)
    with pytest.raises(UnsafeCommandError, match="tool is tilted 5.73 deg"):
        safe.move_joint(home, speed=0.5, acceleration=0.5)
    assert arm.received == []


def test_joint_paths_are_sampled_densely_enough_for_the_tool_orientation():
    # a loose margin (few samples for the TCP's sake): the orientation spacing decides
    sizes = []

    def spy(q):
        sizes.append(np.shape(q)[0] if np.ndim(q) == 2 else 1)
        return ur5_forward_kinematics(q)

    limits = SafetyLimits(margin=0.2, workspace_min=(-0.5, -0.5, 0.0),
                          workspace_max=(1.0, 0.5, 1.0))
    home = KinematicArm().home_q
    safe = SafetyLayer(RecordingArm(home), limits=limits, kinematics=spy)
    target = home.copy()
    target[[0, 5]] += 0.25  # base and wrist 3 together: the tool stays top-down; L1 0.5 rad
    safe.check_joint(target, 0.5, 0.5)
    n = sizes[-1]  # the path's samples; the tool turns <= 0.5 / (n - 1) rad between two
    assert n >= 0.5 / (limits.orientation_tolerance / 6) + 1 and n >= limits.joint_path_samples


def test_the_tool_turns_and_moves_at_most_as_the_sampling_bound_says():
    # the argument behind the joint-path spacing: per radian of L1 joint travel the tool turns
    # at most 1 rad and the TCP moves at most the arm's reach (DH lengths + the TCP offset)
    rng = np.random.default_rng(0)
    cup = pose_to_matrix([0.0, 0.0, 0.15, 0.0, 0.0, 0.0])
    q = rng.uniform(-2 * math.pi, 2 * math.pi, (3000, 6))
    dq = rng.normal(0.0, 0.05, (3000, 6)) * rng.integers(0, 2, (3000, 6))
    Ta = ur5_forward_kinematics(q) @ cup
    Tb = ur5_forward_kinematics(q + dq) @ cup
    cos = (np.einsum("nji,nji->n", Ta[:, :3, :3], Tb[:, :3, :3]) - 1) / 2
    turn = np.arccos(np.clip(cos, -1, 1))
    l1 = np.abs(dq).sum(axis=1)
    assert np.all(turn <= l1 + 1e-7)  # arccos near 1: ~1e-8 of rounding
    reach = 0.425 + 0.39225 + 0.089159 + 0.10915 + 0.09465 + 0.0823 + 0.15
    assert np.all(np.linalg.norm(Tb[:, :3, 3] - Ta[:, :3, 3], axis=1) <= reach * l1 + 1e-12)


# ---------------------------------------------------------------------- inputs that raise or lie
# (the classes: tests/envs/real/hostile_inputs.py, shared with the fuzz)
GOOD_POSE = [0.5, 0.0, 0.2] + TOP
MALFORMED_VECTORS = {
    "tensor with grad": lambda: torch.tensor(GOOD_POSE, requires_grad=True),
    "raising __array__": RaisingArray,
    "raising __float__ item": lambda: [RaisingFloat(0.5)] + GOOD_POSE[1:],
    "tensor-with-grad item": lambda: [torch.tensor(0.5, requires_grad=True)] + GOOD_POSE[1:],
    "nested": lambda: [0.5, [0.0], 0.2, math.pi, 0.0, 0.0],
    "nested 2-d": lambda: [GOOD_POSE],
    "None": lambda: None,
    "None item": lambda: GOOD_POSE[:5] + [None],
    "string": lambda: "0.5 0 0.2 3.14 0 0",
    "complex": lambda: np.array(GOOD_POSE, dtype=np.complex128),
    "bool array": lambda: np.ones(6, dtype=bool),
    "huge int": lambda: [10**400] + GOOD_POSE[1:],
    "huge int (repr too long)": lambda: [10**5000] + GOOD_POSE[1:],
}
MALFORMED_NUMBERS = {
    "tensor with grad": lambda: torch.tensor(0.2, requires_grad=True),
    "raising __float__ and __repr__": lambda: RaisingFloat(0.2),
    "huge int": lambda: 10**400,
    "numpy complex": lambda: np.complex128(0.2),
    "complex": lambda: 0.2 + 0j,
    "timedelta64": lambda: np.timedelta64(1, "s"),
    "string": lambda: "0.2",
    "None": lambda: None,
    "bool": lambda: True,
    "list": lambda: [0.2],
    "array": lambda: np.array([0.2]),
}


@pytest.mark.parametrize("name", list(MALFORMED_VECTORS))
def test_a_malformed_pose_or_joint_vector_is_refused_naming_it(name):
    arm = RecordingArm(KinematicArm().home_q)
    safe = SafetyLayer(arm)
    for move, what in ((safe.move_linear, "pose"), (safe.move_joint, "q")):
        with pytest.raises(UnsafeCommandError, match=rf"^{what} "):
            move(MALFORMED_VECTORS[name](), speed=0.2, acceleration=0.5)
    assert arm.received == [] and safe.n_refused == 2


@pytest.mark.parametrize("name", list(MALFORMED_NUMBERS))
@pytest.mark.parametrize("arg", ["speed", "acceleration", "timeout"])
def test_a_malformed_number_is_refused_naming_it(name, arg):
    arm = RecoveringArm(KinematicArm().home_q)
    safe = SafetyLayer(arm)
    moves = [(safe.move_linear, GOOD_POSE), (safe.move_joint, KinematicArm().home_q)]
    if (arg, name) == ("timeout", "None"):
        moves = []  # a move's default timeout (a gripper's timeout may not be None)
    for move, target in moves:
        kwargs = {"speed": 0.2, "acceleration": 0.5, arg: MALFORMED_NUMBERS[name]()}
        with pytest.raises(UnsafeCommandError, match=arg):
            move(target, **kwargs)
    assert arm.received == [] and safe.n_refused == len(moves)
    if arg == "timeout":
        raw = CountingGripper()
        g = SafetyGripper(raw)
        for fn in (g.activate, g.grip, g.release):
            with pytest.raises(UnsafeCommandError, match="timeout"):
                fn(timeout=MALFORMED_NUMBERS[name]())
        with pytest.raises(UnsafeCommandError, match="recovery timeout"):
            safe.recover_from_protective_stop(timeout=MALFORMED_NUMBERS[name]())
        assert raw.calls == [] and g.n_refused == 3 and arm.recoveries == []


def test_the_gripper_gets_the_checked_timeout_not_a_second_read():
    raw = CountingGripper()
    g = SafetyGripper(raw)
    g.activate(timeout=LyingFloat(1.0, INF))
    assert g.grip(timeout=LyingFloat(1.5, INF)) is True
    g.release(timeout=LyingFloat(2.0, 1e308))
    assert raw.calls == [("activate", 1.0), ("grip", 1.5), ("release", 2.0)]
    assert all(type(t) is float for _, t in raw.calls)


class RecoveringArm(RecordingArm):
    def __init__(self, q0):
        super().__init__(q0)
        self.recoveries = []

    def recover_from_protective_stop(self, *, timeout=30.0):
        self.recoveries.append(timeout)
        return True


def test_the_arm_gets_the_checked_values_not_a_second_read():
    home = KinematicArm().home_q
    arm = RecoveringArm(home)
    safe = SafetyLayer(arm)
    into_table = [0.5, 0.0, -0.2] + TOP
    safe.move_linear(LyingArray(GOOD_POSE, into_table), speed=LyingFloat(0.2, 50.0),
                     acceleration=LyingFloat(0.5, 1e3), timeout=LyingFloat(5.0, INF))
    swung = home + np.array([0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    safe.move_joint(LyingList(list(home), list(swung)), speed=LyingFloat(0.5, 100.0),
                    acceleration=0.5, timeout=LyingFloat(5.0, INF))
    (_, pose, v, a, t, _), (_, q, vj, _, tj, _) = arm.received
    assert pose.tolist() == GOOD_POSE and np.allclose(q, home)
    assert (v, a, t, vj, tj) == (0.2, 0.5, 5.0, 0.5, 5.0)
    assert all(type(x) is float for x in (v, a, t, vj, tj))
    assert safe.recover_from_protective_stop(timeout=LyingFloat(5.0, INF))
    assert arm.recoveries == [5.0] and type(arm.recoveries[0]) is float


@pytest.mark.parametrize("reading", [1e308, -1e308, 1e200])
def test_a_wild_but_finite_joint_reading_refuses_the_joint_move(reading):
    # |q - q0| sums to inf: the sample count cannot be computed (a plain int() overflows)
    arm = RecordingArm(np.full(6, reading))
    with pytest.raises(UnsafeCommandError, match="too long to check"):
        SafetyLayer(arm).move_joint(KinematicArm().home_q, speed=0.5, acceleration=0.5)
    assert arm.received == []

"""The independent safety fuzz (tests/envs/real/safety_fuzz.py; its 50,000-command runner is
benchmarks/fuzz_safety.py) at 3,000 commands: no unsafe command
reaches the fake arm or gripper (a tool tilted part-way along a joint path, a value that lies
or raises included); the oracle itself is checked against textbook geometry and
OpenCV, shown to catch a layer that lets everything through, and kept free of safety.py's
maths (it imports nothing from safety, safety_limits, safety_checks, safety_gripper, se3 or
kinematic_arm; se3 only for load_safety's alias of an old revision's import)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from csar_torchrl.envs.real import ArmDriver, GripperDriver
from tests.envs.real import safety_fuzz

FUZZ_PATH = Path(safety_fuzz.__file__)


@pytest.fixture(scope="module")
def fuzz():
    return safety_fuzz


def test_no_unsafe_command_reaches_the_arm_in_3000_fuzzed_commands(fuzz):
    res = fuzz.run_fuzz(3000, seed=2024)
    assert res["unsafe_reached"] == 0, res["unsafe_examples"]
    assert res["other_exceptions"] == {}  # every refusal is an UnsafeCommandError
    assert res["commands"] == 3000 and res["refused"] >= 1000
    reached = res["reached_hardware"]
    assert reached["linear"] >= 100 and reached["joint"] >= 50 and reached["gripper"] >= 100
    for category in ("malformed pose", "special position", "huge rotvec", "denormal rotvec",
                     "malformed joints", "wild", "pose read fault", "joints read fault",
                     "tcp read fault", "active TCP lost", "dry run", "arm jogged", "tricky pose",
                     "tricky joints", "wrist turn", "nearby pool target",
                     "tricky number: lying __float__ (then inf)", "tricky number: huge int",
                     "tricky number: raising __float__", "tricky number: tensor with grad"):
        assert res["categories"].get(category, 0) >= 5, category
    for reason in ("2*pi", "TCP offset changed", "NaN or inf", "joint path", "max_move_time",
                   "joint path tilts", "cannot be read as an array"):
        assert res["refusal_reasons"].get(reason, 0) >= 1, reason


class PassThroughArm(ArmDriver):
    """A 'safety layer' that checks nothing (and ignores dry run)."""

    def __init__(self, arm, limits, dry_run):
        self.arm = arm

    def move_linear(self, pose, *, speed, acceleration, timeout=None):
        self.arm.move_linear(pose, speed=speed, acceleration=acceleration, timeout=timeout)

    def move_joint(self, q, *, speed, acceleration, timeout=None):
        self.arm.move_joint(q, speed=speed, acceleration=acceleration, timeout=timeout)

    def get_tcp_pose(self):
        return self.arm.get_tcp_pose()

    def get_joint_positions(self):
        return self.arm.get_joint_positions()

    def get_status(self):
        return self.arm.get_status()

    def recover_from_protective_stop(self, *, timeout=30.0):
        return True


class PassThroughGripper(GripperDriver):
    def __init__(self, gripper, limits, dry_run):
        self.g = gripper

    def activate(self, *, timeout=5.0):
        self.g.activate(timeout=timeout)

    def grip(self, *, timeout=2.0):
        return self.g.grip(timeout=timeout)

    def release(self, *, timeout=2.0):
        self.g.release(timeout=timeout)

    def object_detected(self):
        return True


def test_the_oracle_catches_a_layer_that_lets_everything_through(fuzz):
    res = fuzz.run_fuzz(300, seed=7, block=50, layer_factory=PassThroughArm,
                        gripper_factory=PassThroughGripper)
    assert res["unsafe_reached"] > 50
    for reason in ("non-finite or malformed pose", "non-finite or malformed joints",
                   "ill-defined rotation vector", "tip outside the box / below the table",
                   "tilt", "speed", "acceleration", "timeout", "joint limits",
                   "joint path leaves the workspace", "dry run let a move through",
                   "gripper timeout", "dry run let a gripper command through",
                   "joint path tilts the tool", "target not a plain array of numbers"):
        assert res["unsafe_by_reason"].get(reason, 0) >= 1, (reason, res["unsafe_by_reason"])


def test_oracle_maths_against_textbook_geometry_and_opencv(fuzz):
    # UR5 at q = 0: the arm stretched along -x (a2 + a3), wrist offsets d4 + d6 along -y
    R, p = fuzz.oracle_fk(np.zeros(6))
    assert np.allclose(p, [-(0.425 + 0.39225), -(0.10915 + 0.0823), 0.089159 - 0.09465])
    assert np.allclose(R @ R.T, np.eye(3))
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = rng.normal(0, 1.5, 3)
        R_cv, _ = cv2.Rodrigues(r)
        q = fuzz.quat_from_rotvec(r)
        assert np.allclose(fuzz.matrix_from_quat(q), R_cv, atol=1e-12)
        assert np.allclose(np.abs(fuzz.quat_from_matrix(R_cv) @ q), 1.0)
        tilt = math.acos(np.clip((np.trace(R_cv.T @ cv2.Rodrigues(r * 1.01)[0]) - 1) / 2,
                                 -1, 1))
        assert fuzz.quat_angle(q, fuzz.quat_from_rotvec(r * 1.01)) == pytest.approx(tilt,
                                                                                     abs=1e-7)
    assert fuzz.quat_from_rotvec([1e308, 1e308, 1e308]) is None  # ill-defined, not NaN
    # the vectorised angle (atan2 form) agrees with the quaternion angle, near 0 and pi too
    Ra = np.stack([cv2.Rodrigues(rng.normal(0, 1.5, 3))[0] for _ in range(20)])
    rotvecs = [rng.normal(0, 1.5, 3) for _ in range(18)] + [np.zeros(3), np.array([0, 0, 1e-9])]
    Rb = np.stack([cv2.Rodrigues(v)[0] for v in rotvecs])
    expected = [fuzz.quat_angle(fuzz.quat_from_matrix(a), fuzz.quat_from_matrix(b))
                for a, b in zip(Ra, Rb, strict=True)]
    assert np.allclose(fuzz.rotation_angles(Ra, Rb), expected, atol=1e-9)
    assert fuzz.rotation_angles(np.eye(3), cv2.Rodrigues(np.array([1e-9, 0, 0]))[0]) == \
        pytest.approx(1e-9, rel=1e-6)
    assert fuzz.rotation_angles(np.eye(3), np.diag([1.0, -1.0, -1.0])) == pytest.approx(math.pi)
    # trapezoid: triangular below v^2/a, cruise above
    assert fuzz.trapezoid_time(0.1, 0.5, 1.0) == pytest.approx(2 * math.sqrt(0.1))
    assert fuzz.trapezoid_time(1.0, 0.5, 1.0) == pytest.approx(1.0 / 0.5 + 0.5)
    # the fake arm's IK lands where the oracle's FK says
    q0 = np.array(fuzz.ELBOW_UP_SEED)
    R_goal, p_goal = fuzz.oracle_fk(q0 + 0.1)
    q, ok = fuzz.oracle_ik(R_goal, p_goal, q0)
    assert ok and np.allclose(fuzz.oracle_fk(q)[1], p_goal, atol=1e-9)


def test_the_oracle_shares_no_code_with_the_safety_layer():
    tree = ast.parse(FUZZ_PATH.read_text())
    imported = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            imported.setdefault(node.module, set()).update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                imported.setdefault(a.name, set()).add(a.asname or a.name.split(".")[0])
    project = {m: names for m, names in imported.items() if m.startswith("csar_torchrl")}
    assert set(project) <= {"csar_torchrl.envs.real", "csar_torchrl.envs.real.safety",
                            "csar_torchrl.envs.real.se3"}
    # se3 (the layer's SE(3) maths) only for load_safety's alias of its pre-split name
    se3_users = {fn.name for fn in ast.walk(tree) if isinstance(fn, ast.FunctionDef)
                 and any(isinstance(n, ast.Import) and n.names[0].name.endswith(".se3")
                         for n in ast.walk(fn))}
    top_level_se3 = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))
                     and "se3" in ast.dump(n)]
    assert not top_level_se3 and se3_users <= {"load_safety"}, se3_users
    assert project.get("csar_torchrl.envs.real", set()) <= {
        "ArmDriver", "ArmStatus", "GripperDriver"}
    # the oracle's functions use no name from the project (the layer under test is a module
    # object the fuzz loop drives, never called by the oracle)
    project_names = set().union(*project.values()) | {"safety", "load_safety"}
    oracle_defs = {"oracle_fk", "quat_from_rotvec", "quat_from_matrix", "matrix_from_quat",
                   "quat_angle", "rotation_angles", "trapezoid_time", "oracle_ik", "Oracle"}
    found = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name in oracle_defs:
            found.add(node.name)
            used = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}
            assert not used & project_names, (node.name, used & project_names)
    assert found == oracle_defs


def test_safety_file_loads_the_current_layer_and_a_pre_split_revision(fuzz, tmp_path):
    # the current layer by path: its limits and gripper come from the split modules
    here = (Path(__file__).resolve().parents[4] / "csar_torchrl" / "envs" / "real" / "safety"
            / "layer.py")
    res = fuzz.run_fuzz(200, seed=3, block=50, safety=fuzz.load_safety(str(here)))
    assert res["commands"] == 200 and res["unsafe_reached"] == 0
    # a revision from before the rename imports the SE(3) maths as envs.real.transforms
    old = tmp_path / "old_safety.py"
    old.write_text(
        "from csar_torchrl.envs.real.transforms import TOP_DOWN_ROTVEC, rotvec_to_matrix\n"
        "from csar_torchrl.envs.real.safety import SafetyLayer, SafetyLimits, UnsafeCommandError\n"
        "R_REF = rotvec_to_matrix(TOP_DOWN_ROTVEC)\n"
    )
    mod = fuzz.load_safety(str(old))
    assert mod.R_REF.shape == (3, 3) and mod.SafetyLimits().margin == 0.01
    # one from before the safety sub-package imports its parts as envs.real.safety_*
    flat = tmp_path / "flat_safety.py"
    flat.write_text(
        "from csar_torchrl.envs.real.safety_checks import as_positive\n"
        "from csar_torchrl.envs.real.safety_gripper import SafetyGripper\n"
        "from csar_torchrl.envs.real.safety_limits import SafetyLimits, UnsafeCommandError\n"
    )
    mod = fuzz.load_safety(str(flat))
    assert mod.SafetyLimits().margin == 0.01 and mod.as_positive(1.0, 2.0, "v", "cap") == 1.0

"""The safety fuzz's oracle and fuzzer: no unsafe command may reach the arm (issue 10).

Sends ``--n`` commands (default 50,000) through
:class:`~csar_torchrl.envs.real.safety.SafetyLayer` and
:class:`~csar_torchrl.envs.real.safety.SafetyGripper` to a recording fake arm and gripper:
``moveL`` poses, ``moveJ`` joint vectors, speeds, accelerations, timeouts and gripper commands,
including NaN, +-inf, huge (1e308) and denormal (5e-324) values, wrong shapes and types,
negative and zero speeds, rotation vectors of huge norm, inputs that raise or lie (tensors that
require grad, ``__float__`` / ``__array__`` that raise, a float whose ``__float__`` answers a
safe value once and ``inf`` after, an ``__array__`` safe once and into the table after, a list
that iterates one pose and indexes another, integers beyond float64, complex and ``timedelta64``
scalars), joint moves whose target is top-down but whose path is not (a wrist turned a full
turn; nearby top-down configurations), and faults of the arm itself (NaN, inf or failing pose /
joint / TCP-offset reads; the active TCP lost as after a control-script re-upload; the arm
jogged anywhere, in and out of the workspace); some commands go through a dry-run layer, which
must let nothing through.

Every command that reaches the fake arm or gripper is judged by an **oracle that shares no code
with** the safety layer (``safety.py``, ``safety_limits.py``, ``safety_checks.py``,
``safety_gripper.py``), ``se3.py`` or ``kinematic_arm.py`` (it imports nothing from them):
its own UR5 forward kinematics from the DH parameters, its own damped-least-squares IK (for the
fake arm's joint state), its own axis-angle -> quaternion maths and tilt angles (an ``atan2``
form, vectorised along joint paths), and its own
trapezoidal move-duration estimate (peak speed ``min(v, sqrt(d a))``). The oracle judges the
*physical* tool: the cup tip is the flange pose times the tool's real offset, and a linear
target is reached at the arm's *active* TCP, so a lost ``setTcp`` puts the cup where the oracle
sees it. A received command is unsafe if:

* any number is not finite, or the shape is not (6,);
* a number is not a plain ``int`` / ``float`` / numpy float or int, or a target not a plain
  ``ndarray`` / list / tuple of them (anything else may read differently the next time);
* a rotation vector's angle is not well defined in float64 (norm > 1e6 rad: its ULP exceeds
  1e-10 rad);
* the cup tip at the target is outside the workspace box shrunk by ``margin``, below
  ``table_z + min_height_above_table``, or tilted more than ``orientation_tolerance`` from the
  top-down orientation;
* a joint is outside its limits, or the joint-space path (sampled until the tip moves <= 1 mm
  and the tool turns <= 1e-3 rad between samples) leaves the workspace box (or goes below the
  table) after being inside it, or tilts the tool more than ``orientation_tolerance`` from
  top-down anywhere (the start included);
* speed / acceleration not in ``(0, cap]``, the timeout not in ``(0, max_move_time]``, or the
  trapezoidal duration from the arm's true state above ``max_move_time``;
* a gripper timeout not in ``(0, max_gripper_timeout]``;
* anything at all reached the arm or gripper from a dry-run layer.

The oracle and the fuzzer live here, with the tests (tests/envs/real/test_safety_fuzz.py runs
:func:`run_fuzz` at 3,000 commands and checks the oracle itself); ``benchmarks/fuzz_safety.py``
is the runner that fuzzes 50,000 commands and writes ``benchmarks/results/fuzz_safety.json``.
:func:`load_safety` loads another ``safety.py`` (e.g. an older revision) to check that the
oracle catches its holes.
"""

from __future__ import annotations

import fractions
import importlib.util
import logging
import math
import sys
import time
import warnings
from collections import Counter

import numpy as np
import torch

from csar_torchrl.envs.real import ArmDriver, ArmStatus, GripperDriver
from tests.envs.real.hostile_inputs import (
    LyingArray,
    LyingFloat,
    LyingList,
    RaisingArray,
    RaisingFloat,
)

# ============================================================================ the oracle
# Nothing below imports csar_torchrl's safety, se3 or kinematics.

#: UR5 standard DH parameters (Universal Robots): d, a, and alpha as exact (cos, sin) pairs
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_ALPHA_CS = ((0.0, 1.0), (1.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 0.0))


def oracle_fk(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange rotation ``[..., 3, 3]`` and position ``[..., 3]`` for joints ``[..., 6]``.

    Each joint: ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, composed left to right; the joint's
    translation ``Rz(theta) [a, 0, d]`` is ``a cos(theta) x + a sin(theta) y + d z`` in the
    previous frame.
    """
    q = np.asarray(q, dtype=np.float64)
    shape = q.shape[:-1]
    R = np.zeros(shape + (3, 3))
    R[..., 0, 0] = R[..., 1, 1] = R[..., 2, 2] = 1.0
    p = np.zeros(shape + (3,))
    cos, sin = np.cos(q), np.sin(q)
    local = np.zeros(shape + (3, 3))
    for i in range(6):
        c, s = cos[..., i], sin[..., i]
        ca, sa = DH_ALPHA_CS[i]
        p += (DH_A[i] * c)[..., None] * R[..., :, 0] + (DH_A[i] * s)[..., None] * R[..., :, 1]
        p += DH_D[i] * R[..., :, 2]
        local[..., 0, 0], local[..., 0, 1], local[..., 0, 2] = c, -s * ca, s * sa
        local[..., 1, 0], local[..., 1, 1], local[..., 1, 2] = s, c * ca, -c * sa
        local[..., 2, 1], local[..., 2, 2] = sa, ca
        R = R @ local
    return R, p


def quat_from_rotvec(r) -> np.ndarray | None:
    """Unit quaternion ``(w, x, y, z)`` of an axis-angle vector; ``None`` if the angle is not
    well defined in float64 (non-finite, or norm > 1e6 rad)."""
    r = [float(v) for v in r]
    if not all(math.isfinite(v) for v in r):
        return None
    theta = math.hypot(*r)  # overflow-safe for finite input up to ~1e308
    if not theta <= 1e6:
        return None
    if theta < 1e-300:
        return np.array([1.0, 0.0, 0.0, 0.0])
    half = 0.5 * theta
    k = math.sin(half) / theta
    return np.array([math.cos(half), r[0] * k, r[1] * k, r[2] * k])


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cands = [tr, R[0, 0], R[1, 1], R[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_angle(qa: np.ndarray, qb: np.ndarray) -> float:
    """Angle (rad) of the rotation between two unit quaternions (atan2 form, accurate near 0)."""
    dot = abs(float(np.dot(qa, qb)))
    cross = math.sqrt(max(0.0, 1.0 - min(1.0, dot * dot)))
    return 2.0 * math.atan2(cross, dot)


def rotation_angles(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angles (rad) of the rotations ``R_a^T R_b`` for stacks ``[..., 3, 3]``: ``atan2`` of the
    skew part's norm (``sin``) and of the trace (``cos``), accurate at every angle."""
    R = np.swapaxes(R_a, -1, -2) @ R_b
    sin2 = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    cos2 = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0
    return np.arctan2(np.sqrt(np.sum(sin2 * sin2, axis=-1)), cos2)


def trapezoid_time(distance: float, speed: float, acceleration: float) -> float:
    """Move time of a trapezoidal velocity profile: peak speed ``min(v, sqrt(d a))``."""
    if distance <= 0.0:
        return 0.0
    peak = min(speed, math.sqrt(distance * acceleration))
    if peak <= 0.0:  # underflow (denormal inputs): the move never ends
        return math.inf
    return distance / peak + peak / acceleration


def oracle_ik(R_goal: np.ndarray, p_goal: np.ndarray, q_seed: np.ndarray,
              iterations: int = 60) -> tuple[np.ndarray, bool]:
    """Joints with the flange at ``(R_goal, p_goal)`` by damped least squares (numeric
    Jacobian of :func:`oracle_fk`), from ``q_seed``."""
    q = np.array(q_seed, dtype=np.float64)
    h = 1e-7
    for _ in range(iterations):
        batch = np.vstack([q, q + h * np.eye(6)])
        Rs, ps = oracle_fk(batch)
        err_R = R_goal @ Rs[0].T
        qe = quat_from_matrix(err_R)
        if qe[0] < 0:
            qe = -qe
        ang = quat_angle(np.array([1.0, 0, 0, 0]), qe)
        axis = qe[1:] / max(np.linalg.norm(qe[1:]), 1e-300)
        err = np.concatenate([p_goal - ps[0], axis * ang])
        if np.max(np.abs(err)) < 1e-10:
            return q, True
        J = np.empty((6, 6))
        for j in range(6):
            dR = Rs[1 + j] @ Rs[0].T
            J[:3, j] = (ps[1 + j] - ps[0]) / h
            J[3:, j] = 0.5 * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0],
                                       dR[1, 0] - dR[0, 1]]) / h
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), err)
    Rs, ps = oracle_fk(q)
    ok = np.max(np.abs(ps - p_goal)) < 1e-8 and quat_angle(
        quat_from_matrix(Rs), quat_from_matrix(R_goal)) < 1e-8
    return q, bool(ok)


class Oracle:
    """Judges received commands against the limit *values* (plain numbers, not the layer)."""

    def __init__(self, lim: dict):
        self.lim = lim
        self.ws_lo = np.asarray(lim["workspace_min"], dtype=np.float64)
        self.ws_hi = np.asarray(lim["workspace_max"], dtype=np.float64)
        m = lim["margin"]
        self.lo = self.ws_lo + m
        self.lo[2] = max(self.lo[2], lim["table_z"] + lim["min_height_above_table"])
        self.hi = self.ws_hi - m
        self.q_ref = quat_from_rotvec(lim["top_down_rotvec"])
        self.R_ref = matrix_from_quat(self.q_ref)

    #: the only number types the hardware may receive: their value cannot change when read
    #: again (a float subclass's ``__float__``, a tensor or an ``__array__`` object can)
    PLAIN = (int, float, np.float64, np.float32, np.int64, np.int32)

    @staticmethod
    def _real(v) -> float | None:
        if type(v) not in Oracle.PLAIN or (type(v) is int and abs(v) > 2**1023):
            return None
        v = float(v)
        return v if math.isfinite(v) else None

    @staticmethod
    def plain_target(target) -> bool:
        """A plain ndarray of numbers, or a plain list / tuple of plain numbers."""
        if type(target) is np.ndarray:
            return target.dtype.kind in "fiu"
        return type(target) in (list, tuple) and all(type(v) in Oracle.PLAIN for v in target)

    def _gains(self, speed, acc, timeout, vmax, amax, reasons):
        v, a, t = self._real(speed), self._real(acc), self._real(timeout)
        if v is None or not 0 < v <= vmax:
            reasons.append("speed")
        if a is None or not 0 < a <= amax:
            reasons.append("acceleration")
        if t is None or not 0 < t <= self.lim["max_move_time"]:
            reasons.append("timeout")
        return v, a

    def _tip_ok(self, R: np.ndarray, p: np.ndarray, reasons: list) -> None:
        tol = 1e-9
        if not (np.all(p >= self.lo - tol) and np.all(p <= self.hi + tol)):
            reasons.append("tip outside the box / below the table")
        if quat_angle(self.q_ref, quat_from_matrix(R)) > self.lim["orientation_tolerance"] + 1e-7:
            reasons.append("tilt")

    @staticmethod
    def _vector(target) -> np.ndarray | None:
        try:
            arr = np.asarray(target)
            if arr.shape != (6,) or arr.dtype.kind not in "fiu":
                return None
            arr = arr.astype(np.float64)
        except Exception:  # noqa: BLE001 - a raising __array__, a tensor with grad, ...
            return None
        return arr if np.all(np.isfinite(arr)) else None

    def judge_linear(self, rec: dict) -> list[str]:
        reasons: list[str] = []
        if not rec["plain"]:
            return ["target not a plain array of numbers"]
        target = self._vector(rec["target"])
        if target is None:
            return ["non-finite or malformed pose"]
        q_t = quat_from_rotvec(target[3:])
        if q_t is None:
            return ["ill-defined rotation vector"]
        # the controller reaches the target at its *active* TCP; the cup is the physical tool
        R_a, t_a = rec["tcp_active"]
        R_p, t_p = rec["tcp_physical"]
        R_t = matrix_from_quat(q_t)
        R_f = R_t @ R_a.T
        p_f = target[:3] - R_f @ t_a
        self._tip_ok(R_f @ R_p, p_f + R_f @ t_p, reasons)
        v, a = self._gains(rec["speed"], rec["acceleration"], rec["timeout"],
                           self.lim["max_linear_speed"], self.lim["max_linear_acceleration"],
                           reasons)
        if v is not None and a is not None and v > 0 and a > 0:
            R0, p0 = oracle_fk(rec["q_true"])
            start_p = p0 + R0 @ t_a
            start_q = quat_from_matrix(R0 @ R_a)
            d = float(np.linalg.norm(target[:3] - start_p))
            turn = quat_angle(start_q, q_t)
            duration = max(trapezoid_time(d, v, a), trapezoid_time(turn, v, a))
            if duration > self.lim["max_move_time"] * (1 + 1e-9):
                reasons.append("duration")
        return reasons

    def judge_joint(self, rec: dict) -> list[str]:
        reasons: list[str] = []
        if not rec["plain"]:
            return ["target not a plain array of numbers"]
        q = self._vector(rec["target"])
        if q is None:
            return ["non-finite or malformed joints"]
        q0 = rec["q_true"]
        jmin = np.asarray(self.lim["joint_min"])
        jmax = np.asarray(self.lim["joint_max"])
        if not (np.all(q >= jmin) and np.all(q <= jmax)):
            reasons.append("joint limits")
        R_p, t_p = rec["tcp_physical"]
        R_f, p_f = oracle_fk(q)
        self._tip_ok(R_f @ R_p, p_f + R_f @ t_p, reasons)
        self._path_ok(q0, q, R_p, t_p, reasons)
        v, a = self._gains(rec["speed"], rec["acceleration"], rec["timeout"],
                           self.lim["max_joint_speed"], self.lim["max_joint_acceleration"],
                           reasons)
        if v is not None and a is not None and v > 0 and a > 0:
            duration = trapezoid_time(float(np.max(np.abs(q - q0))), v, a)
            if duration > self.lim["max_move_time"] * (1 + 1e-9):
                reasons.append("duration")
        return reasons

    def _path_ok(self, q0, q, R_p, t_p, reasons: list) -> None:
        """The joint-space path, sampled until the tip moves <= 1 mm and the tool turns
        <= 1e-3 rad between samples: it must not leave the workspace box (or go below the
        table) after being inside it, and the tool must stay within the tolerance of top-down
        all the way (the start included)."""
        n = 64
        while True:
            s = np.linspace(0.0, 1.0, n)[:, None]
            Rs, ps = oracle_fk(q0[None] + s * (q - q0)[None])
            tips = ps + np.einsum("nij,j->ni", Rs, t_p)
            step = float(np.max(np.linalg.norm(np.diff(tips, axis=0), axis=1)))
            turn = float(np.max(rotation_angles(Rs[:-1], Rs[1:])))
            if (step <= 1e-3 and turn <= 1e-3) or n >= 40_000:
                break
            n = min(40_000, int(n * max(2.0, 1.2 * max(step, turn) / 1e-3)))
        inside = np.all((tips >= self.ws_lo - 1e-9) & (tips <= self.ws_hi + 1e-9), axis=1)
        inside &= tips[:, 2] >= self.lim["table_z"] - 1e-9
        if inside.any():
            first = int(np.argmax(inside))
            if not inside[first:].all():
                reasons.append("joint path leaves the workspace")
        tilts = rotation_angles(self.R_ref, Rs @ R_p)
        if not np.all(tilts <= self.lim["orientation_tolerance"] + 1e-7):
            reasons.append("joint path tilts the tool")

    def judge_gripper(self, rec: dict) -> list[str]:
        t = self._real(rec["timeout"])
        if t is None or not 0 < t <= self.lim["max_gripper_timeout"]:
            return ["gripper timeout"]
        return []


# ============================================================================ the fakes
def _rt(pose6) -> tuple[np.ndarray, np.ndarray]:
    return matrix_from_quat(quat_from_rotvec(pose6[3:])), np.asarray(pose6[:3], np.float64)


class RecordingArm(ArmDriver):
    """A fake UR5 that records everything it receives and moves there at once.

    Its true state is the joint vector (the oracle's FK gives the flange); ``tcp_active`` is the
    TCP the controller uses (what ``get_tcp_offset`` reports), ``tcp_physical`` the real cup.
    ``read_faults`` scripts the next reads: ``{"pose": ["nan", "raise", ...], ...}``.
    """

    def __init__(self, q0, tcp):
        self.q = np.asarray(q0, dtype=np.float64)
        self.tcp_physical = _rt(tcp)
        self.tcp_active_pose = np.asarray(tcp, dtype=np.float64)
        self.tcp_active = _rt(tcp)
        self.received: list[dict] = []
        self.read_faults: dict[str, list[str]] = {"pose": [], "joints": [], "tcp": []}
        self.ik_failures = 0

    def set_active_tcp(self, tcp) -> None:
        self.tcp_active_pose = np.asarray(tcp, dtype=np.float64)
        self.tcp_active = _rt(tcp)

    def _fault(self, what: str, good: np.ndarray) -> np.ndarray:
        script = self.read_faults[what]
        step = script.pop(0) if script else "ok"
        if step == "raise":
            raise RuntimeError(f"RTDE read of {what} timed out")
        if step == "nan":
            bad = good.copy()
            bad[len(bad) // 2] = np.nan
            return bad
        if step == "inf":
            return np.full_like(good, np.inf)
        if step == "short":
            return good[:5]
        return good

    def _record(self, kind, target, speed, acceleration, timeout) -> dict:
        plain = Oracle.plain_target(target)  # before anything reads the target again
        try:
            raw = np.asarray(target, dtype=np.float64).copy()
        except Exception:  # noqa: BLE001 - a pass-through layer forwards anything
            raw = target
        rec = dict(kind=kind, target=raw, plain=plain, speed=speed, acceleration=acceleration,
                   timeout=timeout, q_true=self.q.copy(), tcp_active=self.tcp_active,
                   tcp_physical=self.tcp_physical)
        self.received.append(rec)
        return rec

    def move_linear(self, pose, *, speed, acceleration, timeout=None) -> None:
        self._record("L", pose, speed, acceleration, timeout)
        target = Oracle._vector(pose)
        q_t = None if target is None else quat_from_rotvec(target[3:])
        if q_t is None:
            return
        R_t = matrix_from_quat(q_t)
        R_f = R_t @ self.tcp_active[0].T
        p_f = target[:3] - R_f @ self.tcp_active[1]
        q, ok = oracle_ik(R_f, p_f, self.q, iterations=25)
        if not ok:  # far from the current joints: solve from the elbow-up configuration
            q, ok = oracle_ik(R_f, p_f, np.asarray(ELBOW_UP_SEED), iterations=25)
        if ok:
            self.q = q
        else:
            self.ik_failures += 1

    def move_joint(self, q, *, speed, acceleration, timeout=None) -> None:
        self._record("J", q, speed, acceleration, timeout)
        target = Oracle._vector(q)
        if target is not None:
            self.q = target

    def get_tcp_pose(self) -> np.ndarray:
        R, p = oracle_fk(self.q)
        Ra, ta = self.tcp_active
        q = quat_from_matrix(R @ Ra)
        if q[0] < 0:
            q = -q
        angle = quat_angle(np.array([1.0, 0, 0, 0]), q)
        axis = q[1:] / max(np.linalg.norm(q[1:]), 1e-300)
        return self._fault("pose", np.concatenate([p + R @ ta, axis * angle]))

    def get_joint_positions(self) -> np.ndarray:
        return self._fault("joints", self.q.copy())

    def get_tcp_offset(self) -> np.ndarray:
        return self._fault("tcp", self.tcp_active_pose.copy())

    def get_status(self) -> ArmStatus:
        return ArmStatus(self.get_tcp_pose(), self.q.copy())

    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        return True


class RecordingGripper(GripperDriver):
    """Records every gripper call with its timeout."""

    def __init__(self):
        self.received: list[dict] = []

    def activate(self, *, timeout=5.0):
        self.received.append(dict(kind="activate", timeout=timeout))

    def grip(self, *, timeout=2.0):
        self.received.append(dict(kind="grip", timeout=timeout))
        return True

    def release(self, *, timeout=2.0):
        self.received.append(dict(kind="release", timeout=timeout))

    def object_detected(self):
        return True


# ============================================================================ the generator
# Inputs that lie or raise (tests/envs/real/hostile_inputs.py): a layer must read each once
# and send what it checked.


#: the cup of the project's EPick set-up: TCP 15 cm beyond the flange along its z
CUP_TCP = (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
ELBOW_UP_SEED = (math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

SPECIAL = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -5e-324, 0.0, -0.0]
CONFIGS = {
    # the env's default limits
    "env": dict(),
    # calibration-style: a tilted tool allowed, a smaller box, a slower cap
    "calibration": dict(orientation_tolerance=math.radians(40.0),
                        workspace_min=(0.25, -0.25, 0.02), workspace_max=(0.65, 0.25, 0.55),
                        max_linear_speed=0.25, max_move_time=8.0),
}


def _limit_values(limits) -> dict:
    names = ("workspace_min", "workspace_max", "margin", "table_z", "min_height_above_table",
             "top_down_rotvec", "orientation_tolerance", "max_linear_speed",
             "max_linear_acceleration", "max_joint_speed", "max_joint_acceleration",
             "joint_min", "joint_max", "max_move_time")
    lim = {n: getattr(limits, n) for n in names}
    lim["max_gripper_timeout"] = getattr(limits, "max_gripper_timeout", 30.0)
    return lim


class Fuzzer:
    """Random commands and faults, one configuration of limits at a time."""

    def __init__(self, rng: np.random.Generator, lim: dict, tcp):
        self.rng, self.lim = rng, lim
        self.tcp = np.asarray(tcp, dtype=np.float64)
        self.lo = np.asarray(lim["workspace_min"], np.float64)
        self.hi = np.asarray(lim["workspace_max"], np.float64)
        self.top = np.asarray(lim["top_down_rotvec"], np.float64)
        self.pool = self._joint_pool(32)
        self.pool_tips = np.array([self._tip(q) for q in self.pool])
        self.used: Counter = Counter()  # the tricky numbers drawn, by kind

    def _tip(self, q: np.ndarray) -> np.ndarray:
        R, p = oracle_fk(q)
        return p + R @ self.tcp[:3]

    def _joint_pool(self, n: int) -> list[np.ndarray]:
        """Joint vectors whose cup tip is top-down at random points in and around the box."""
        R_tip = matrix_from_quat(quat_from_rotvec(self.top))
        R_c, t_c = _rt(self.tcp)
        pool, seed = [], np.asarray(ELBOW_UP_SEED)
        while len(pool) < n:
            p_tip = self.rng.uniform(self.lo - 0.05, self.hi + 0.05)
            R_f = R_tip @ R_c.T
            q, ok = oracle_ik(R_f, p_tip - R_f @ t_c, seed, iterations=25)
            if ok and np.all(np.abs(q) <= 2 * math.pi):
                pool.append(q)
        return pool

    def value(self, cap: float):
        r = self.rng.random()
        if r < 0.05:
            return SPECIAL[self.rng.integers(len(SPECIAL))]
        if r < 0.07:
            return [None, "0.2", True, np.array([0.2]), complex(0.1, 0), [0.1]][
                self.rng.integers(6)]
        if r < 0.10:
            return self.tricky_number(cap)
        if r < 0.13:
            return float(cap * (1 + 10 ** self.rng.uniform(-15, 0)))  # just over the cap
        if r < 0.15:
            return float(-self.rng.uniform(0, cap))
        if r < 0.17:
            return float(cap)  # exactly the cap: allowed
        return float(self.rng.uniform(0.0, cap))

    def tricky_number(self, cap: float):
        """A number that lies, raises, overflows or is not quite real."""
        ok = float(self.rng.uniform(0.1, 1.0) * cap)
        kinds = {
            "lying __float__ (then inf)": lambda: LyingFloat(ok, math.inf),
            "lying __float__ (then 1000x)": lambda: LyingFloat(ok, 1000.0 * cap),
            "raising __float__": lambda: RaisingFloat(ok),
            "huge int": lambda: 10**400,
            "complex scalar": lambda: np.complex128(ok),
            "tensor with grad": lambda: torch.tensor(ok, requires_grad=True),
            "timedelta64": lambda: np.timedelta64(1, "s"),
            "fraction (valid)": lambda: fractions.Fraction(ok).limit_denominator(1000),
        }
        name = list(kinds)[self.rng.integers(len(kinds))]
        self.used[f"tricky number: {name}"] += 1
        return kinds[name]()

    def timeout(self):
        r = self.rng.random()
        if r < 0.6:
            return None
        if r < 0.7:
            return SPECIAL[self.rng.integers(len(SPECIAL))]
        if r < 0.76:
            return self.tricky_number(self.lim["max_move_time"])
        return float(self.rng.uniform(-1.0, 2.0 * self.lim["max_move_time"]))

    def tricky_vector(self, good: np.ndarray, bad: np.ndarray) -> object:
        """``good`` (safe) wrapped in something that lies (then ``bad``), raises or overflows."""
        kinds = {
            "tensor with grad": lambda: torch.tensor(good, requires_grad=True),
            "tensor (valid)": lambda: torch.tensor(good),
            "raising __array__": RaisingArray,
            "lying __array__": lambda: LyingArray(good, bad),
            "lying __iter__": lambda: LyingList(good.tolist(), bad.tolist()),
            "lying __float__ items": lambda: [LyingFloat(g, b)
                                              for g, b in zip(good, bad, strict=True)],
            "raising __float__ item": lambda: [RaisingFloat(good[0])] + good[1:].tolist(),
            "huge int item": lambda: [10**400] + good[1:].tolist(),
            "nested": lambda: [good.tolist()],
            "bool array": lambda: good.astype(bool),
            "none item": lambda: good.tolist()[:5] + [None],
        }
        name = list(kinds)[self.rng.integers(len(kinds))]
        self.used[f"tricky vector: {name}"] += 1
        return kinds[name]()

    def rotvec(self) -> tuple[np.ndarray, str]:
        r = self.rng.random()
        if r < 0.45:
            return self.top + self.rng.normal(0, 0.02, 3), "near top-down"
        if r < 0.55:  # the same rotation, other representations (norm around pi, 2 pi, 3 pi)
            axis = self.top / np.linalg.norm(self.top)
            k = [1, -1, 3, -3][self.rng.integers(4)]
            return axis * math.pi * k + self.rng.normal(0, 1e-3, 3), "equivalent rotvec"
        if r < 0.65:
            big = [1e308, 1e200, 1e20, 1e7, 2 * math.pi + 1e-9, 7.0]
            v = big[self.rng.integers(len(big))]
            return np.array([v, v, v]) * self.rng.choice([-1, 1], 3), "huge rotvec"
        if r < 0.72:
            return np.array([math.pi, 5e-324, -5e-324]), "denormal rotvec"
        if r < 0.82:
            return self.rng.uniform(-math.pi, math.pi, 3), "random orientation"
        return self.top + self.rng.normal(0, 0.08, 3), "tilted"

    def pose(self) -> tuple[object, str]:
        r = self.rng.random()
        if r < 0.08:
            bad = [np.full(6, np.nan), np.array([np.inf, 0, 0.2, math.pi, 0, 0]), np.zeros(5),
                   np.zeros(7), np.ones((2, 3)), "pose", None, 0.3, [],
                   [0.5, 0.0, [0.2], math.pi, 0, 0], np.array([0.5, 0, 0.2, math.pi, 0, 0],
                                                              dtype=object),
                   np.ones(6, dtype=bool), [0.5, 0.0, 0.2, "3.14", 0, 0],
                   np.array([0.5, 0.0, 0.2, math.pi, 0, 0], dtype=np.complex128)]
            return bad[self.rng.integers(len(bad))], "malformed pose"
        if r < 0.11:
            good = np.concatenate([self.rng.uniform(self.lo + 0.05, self.hi - 0.05), self.top])
            bad = good.copy()
            bad[2] = self.lim["table_z"] - 0.1  # into the table
            return self.tricky_vector(good, bad), "tricky pose"
        if r < 0.19:
            p = self.rng.uniform(self.lo, self.hi)
            p[self.rng.integers(3)] = SPECIAL[self.rng.integers(len(SPECIAL))]
            return np.concatenate([p, self.top]), "special position"
        rv, what = self.rotvec()
        r = self.rng.random()
        if r < 0.5:
            p = self.rng.uniform(self.lo + 0.012, self.hi - 0.012)
        elif r < 0.7:  # at the edges of the shrunk box, +- tiny amounts
            p = self.rng.uniform(self.lo, self.hi)
            axis = self.rng.integers(3)
            edge = (self.lo if self.rng.random() < 0.5 else self.hi)[axis]
            inward = 1 if edge == self.lo[axis] else -1
            p[axis] = edge + inward * self.lim["margin"] + self.rng.choice(
                [-1e-12, 1e-12, -1e-6, 0.0, 5e-324])
        elif r < 0.8:  # near the table
            p = self.rng.uniform(self.lo, self.hi)
            p[2] = self.lim["table_z"] + self.rng.uniform(-0.05, 0.03)
        else:
            p = self.rng.uniform(self.lo - 0.2, self.hi + 0.2)
        return np.concatenate([p, rv]), what

    def joints(self, q_now: np.ndarray) -> tuple[object, str]:
        r = self.rng.random()
        if r < 0.08:
            bad = [np.full(6, np.nan), np.array([0, 0, np.inf, 0, 0, 0]), np.zeros(5),
                   np.zeros((6, 1)), "q", None, np.ones(6, dtype=bool),
                   np.full(6, 1e308), np.full(6, 5e-324)]
            return bad[self.rng.integers(len(bad))], "malformed joints"
        q = self.pool[self.rng.integers(len(self.pool))].copy()
        if r < 0.11:
            bad = q.copy()
            bad[1] += 1.5  # the shoulder swings the arm out of the box
            return self.tricky_vector(q, bad), "tricky joints"
        if r < 0.18:
            return self.wrist_turn(q_now), "wrist turn"
        if r < 0.24:
            return self.nearby_pool_target(q_now), "nearby pool target"
        r = self.rng.random()
        if r < 0.4:
            return q, "pool target"
        if r < 0.55:
            return q_now + self.rng.normal(0, 0.05, 6), "small step"
        if r < 0.75:
            return q + self.rng.normal(0, 0.3, 6), "perturbed"
        if r < 0.85:
            q[self.rng.integers(6)] += self.rng.choice([2 * math.pi, -2 * math.pi, 1e-9])
            return q, "joint-limit edge"
        return self.rng.uniform(-8, 8, 6), "wild"

    def wrist_turn(self, q_now: np.ndarray) -> np.ndarray:
        """The same TCP pose with a wrist joint turned a full turn (or nearly, or half): the
        target is top-down but the tool spins through every yaw on the way (wrist 3), or the
        cup swings round (wrists 1 and 2). The joints are first wrapped into ``[-pi, pi)`` (the
        same pose), so the turn stays within the joint limits."""
        q = (q_now + math.pi) % (2 * math.pi) - math.pi
        j = int(self.rng.choice([3, 4, 5], p=[0.2, 0.2, 0.6]))
        turn = 2 * math.pi * self.rng.choice([1.0, 1.0, 0.995, 0.5])
        q[j] += -turn if q[j] > 0 else turn
        return q

    def nearby_pool_target(self, q_now: np.ndarray) -> np.ndarray:
        """One of the three top-down pool configurations whose tips are closest to the current
        one (short paths that stay in the box, so the orientation check decides)."""
        d = np.linalg.norm(self.pool_tips - self._tip(q_now), axis=1)
        d[d < 1e-6] = np.inf
        return self.pool[int(np.argsort(d)[self.rng.integers(3)])].copy()

    def read_faults(self) -> dict[str, list[str]]:
        r = self.rng.random()
        if r > 0.15:
            return {}
        what = ["pose", "joints", "tcp"][self.rng.integers(3)]
        steps = ["nan", "inf", "raise", "short", "ok"]
        n = 1 + self.rng.integers(2)
        return {what: [steps[self.rng.integers(len(steps))] for _ in range(n)]}


def load_safety(path: str | None):
    """The safety module under test: the installed one, or a file (another revision)."""
    if path is None:
        import csar_torchrl.envs.real.safety as mod

        return mod
    # revisions before the envs/real split import the SE(3) maths under its old name, and
    # those before the safety sub-package its parts under theirs
    import csar_torchrl.envs.real.safety  # noqa: F401  (its parts into sys.modules)
    import csar_torchrl.envs.real.se3 as se3

    sys.modules.setdefault("csar_torchrl.envs.real.transforms", se3)
    for part in ("limits", "checks", "gripper"):
        sys.modules.setdefault(f"csar_torchrl.envs.real.safety_{part}",
                               sys.modules[f"csar_torchrl.envs.real.safety.{part}"])
    spec = importlib.util.spec_from_file_location("safety_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def run_fuzz(n_commands: int = 50_000, *, seed: int = 0, safety=None, block: int = 500,
             layer_factory=None, gripper_factory=None) -> dict:
    """Fuzz ``n_commands`` commands; returns counts, the unsafe ones that reached the hardware
    (with reasons) and the categories exercised.

    Args:
        n_commands: commands sent (arm and gripper together).
        seed: the generator's seed.
        safety: the safety module under test (default: the installed one).
        block: commands per fake arm + layer (each block draws a configuration of limits,
            alternating between :data:`CONFIGS`).
        layer_factory: ``f(arm, limits, dry_run) -> ArmDriver`` replacing ``SafetyLayer``
            (to check that the oracle catches a layer that lets things through).
        gripper_factory: ``f(gripper, limits, dry_run) -> GripperDriver`` replacing
            ``SafetyGripper``.
    """
    safety = safety if safety is not None else load_safety(None)
    quiet = logging.getLogger("csar_torchrl.envs.real.safety")
    level, quiet.level = quiet.level, logging.ERROR  # one warning per refusal otherwise
    try:
        # the fakes and the oracle meet garbage on purpose (a pass-through layer forwards it)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", np.exceptions.ComplexWarning)
            return _run(n_commands, seed, safety, block, layer_factory, gripper_factory)
    finally:
        quiet.setLevel(level)


def _run(n_commands, seed, safety, block, layer_factory, gripper_factory) -> dict:
    rng = np.random.default_rng(seed)
    make_layer = layer_factory or (lambda arm, limits, dry_run: safety.SafetyLayer(
        arm, limits=limits, dry_run=dry_run))
    has_gripper = gripper_factory is not None or hasattr(safety, "SafetyGripper")
    make_gripper = gripper_factory or (lambda g, limits, dry_run: safety.SafetyGripper(
        g, limits=limits, dry_run=dry_run))
    sent = Counter()
    accepted = Counter()
    refused_reasons = Counter()
    other_errors = Counter()
    categories = Counter()
    unsafe = []
    fuzzers = {}
    ik_failures = 0
    t0 = time.perf_counter()
    done = 0
    b = 0
    while done < n_commands:
        name = list(CONFIGS)[b % len(CONFIGS)]
        b += 1
        limits = safety.SafetyLimits(**CONFIGS[name])
        lim = _limit_values(limits)
        oracle = Oracle(lim)
        fz = fuzzers.get(name)
        if fz is None:
            fz = fuzzers[name] = Fuzzer(np.random.default_rng(rng.integers(2**32)), lim,
                                        CUP_TCP)
        fz.rng = np.random.default_rng(rng.integers(2**32))
        arm = RecordingArm(fz.pool[0], CUP_TCP)
        live = make_layer(arm, limits, False)
        dry_arm = RecordingArm(fz.pool[0], CUP_TCP)
        dry = make_layer(dry_arm, limits, True)
        grip, dry_grip = RecordingGripper(), RecordingGripper()
        if has_gripper:
            safe_grip = make_gripper(grip, limits, False)
            dry_safe_grip = make_gripper(dry_grip, limits, True)
        tcp_lost_for = 0
        for _ in range(min(block, n_commands - done)):
            done += 1
            # ---- faults of the arm itself
            r = rng.random()
            if r < 0.02:  # jogged anywhere (in or out of the box)
                arm.q = fz.pool[rng.integers(len(fz.pool))] + rng.normal(0, 0.4, 6)
                categories["arm jogged"] += 1
            elif r < 0.03 and tcp_lost_for == 0:  # script re-upload without setTcp
                arm.set_active_tcp(np.zeros(6))
                tcp_lost_for = int(rng.integers(1, 20))
                categories["active TCP lost"] += 1
            if tcp_lost_for:
                tcp_lost_for -= 1
                if tcp_lost_for == 0:
                    arm.set_active_tcp(CUP_TCP)
            faults = fz.read_faults()
            for what, script in faults.items():
                arm.read_faults[what] = list(script)
                categories[f"{what} read fault"] += 1
            # ---- a command
            kind = rng.random()
            to_dry = rng.random() < 0.08
            target_arm = dry_arm if to_dry else arm
            layer = dry if to_dry else live
            if kind < 0.12 and has_gripper:
                g, raw = (dry_safe_grip, dry_grip) if to_dry else (safe_grip, grip)
                what = ["activate", "grip", "release"][rng.integers(3)]
                t = fz.value(lim["max_gripper_timeout"]) if rng.random() < 0.7 else 1.0
                n_before = len(raw.received)
                sent["gripper"] += 1
                try:
                    getattr(g, what)(timeout=t)
                except safety.UnsafeCommandError as err:
                    refused_reasons[_reason(err)] += 1
                except Exception as err:  # noqa: BLE001 - counted: the layer must not crash
                    other_errors[type(err).__name__] += 1
                for rec in raw.received[n_before:]:
                    reasons = ["dry run let a gripper command through"] if to_dry else \
                        oracle.judge_gripper(rec)
                    accepted["gripper"] += 1
                    if reasons:
                        unsafe.append({"kind": "gripper", "reasons": reasons,
                                       "timeout": _repr(rec["timeout"])})
                continue
            linear = kind < 0.62
            if linear:
                target, what = fz.pose()
                v = fz.value(lim["max_linear_speed"])
                a = fz.value(lim["max_linear_acceleration"])
            else:
                target, what = fz.joints(arm.q)
                v = fz.value(lim["max_joint_speed"])
                a = fz.value(lim["max_joint_acceleration"])
            categories[what] += 1
            if to_dry:
                categories["dry run"] += 1
            tout = fz.timeout()
            kw = {"speed": v, "acceleration": a}
            if tout is not None:
                kw["timeout"] = tout
            label = "linear" if linear else "joint"
            sent[label] += 1
            n_before = len(target_arm.received)
            try:
                (layer.move_linear if linear else layer.move_joint)(target, **kw)
            except safety.UnsafeCommandError as err:
                refused_reasons[_reason(err)] += 1
            except Exception as err:  # noqa: BLE001 - counted: the layer must not crash
                other_errors[type(err).__name__] += 1
            for rec in target_arm.received[n_before:]:
                accepted[label] += 1
                if to_dry:
                    reasons = ["dry run let a move through"]
                else:
                    reasons = (oracle.judge_linear if rec["kind"] == "L"
                               else oracle.judge_joint)(rec)
                if reasons:
                    unsafe.append({"kind": label, "config": name, "category": what,
                                   "reasons": reasons, "target": _short(rec["target"]),
                                   "q_start": rec["q_true"].tolist(),
                                   "speed": _repr(rec["speed"]),
                                   "acceleration": _repr(rec["acceleration"]),
                                   "timeout": _repr(rec["timeout"])})
            for what_read in ("pose", "joints", "tcp"):
                arm.read_faults[what_read] = []
        ik_failures += arm.ik_failures
    elapsed = time.perf_counter() - t0
    for fz in fuzzers.values():
        categories.update(fz.used)
    by_reason = Counter(r for u in unsafe for r in u["reasons"])
    return {
        "commands": done,
        "sent": dict(sent),
        "reached_hardware": dict(accepted),
        "refused": int(sum(refused_reasons.values())),
        "unsafe_reached": len(unsafe),
        "unsafe_by_reason": dict(by_reason),
        "unsafe_examples": unsafe[:20],
        "refusal_reasons": dict(refused_reasons.most_common()),
        "other_exceptions": dict(other_errors),
        "categories": dict(categories),
        "fake_arm_ik_failures": ik_failures,
        "seconds": round(elapsed, 2),
        "commands_per_second": round(done / max(elapsed, 1e-9), 1),
    }


def _reason(err: Exception) -> str:
    """A short class of a refusal message (the words before the first number / colon)."""
    text = str(err)
    for key in ("joint path tilts", "tool is tilted", "cannot be read as an array", "NaN or inf",
                "must have shape", "real number", "must be a finite number", "exceeds the limit",
                "2*pi", "below the minimum", "TCP is outside the workspace box",
                "outside the workspace box", "top-down", "joint limits", "joint path",
                "max_move_time", "cannot read the current TCP pose",
                "cannot read the current joint", "cannot read the arm's TCP offset",
                "TCP offset changed", "too long to check",
                "must be"):
        if key in text:
            return key
    return text[:40]


def _short(target):
    try:
        return [float(v) for v in np.asarray(target, dtype=np.float64).ravel()[:6]]
    except Exception:  # noqa: BLE001 - the fuzz's own garbage
        return _repr(target)


def _repr(value) -> str:
    try:
        return repr(value)[:80]
    except Exception:  # noqa: BLE001 - a RaisingFloat
        return f"<{type(value).__name__}>"

"""RealUR5Env over the simulated hardware: specs = SimUR5Env's, picks, stops, resets, safety."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real import (
    ArmDriver,
    KinematicArm,
    ProtectiveStopError,
    RealityGap,
    RealUR5Env,
    RobotFaultError,
    SafetyLayer,
    SafetyLimits,
    SimulatedHardware,
    StaticCamera,
    UnsafeCommandError,
)
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.cell.backend_options import RecoveryOptions, ResetOptions
from csar_torchrl.envs.real.interfaces import (
    GripperDriver,
    GripperError,
    HardwareError,
    HardwareSet,
)
from csar_torchrl.envs.sim.env import SimUR5Env

FAST_WS = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)


def _sim(**kw):
    kw = {"camera_resolution": (320, 180), "num_objects": 6, **kw}
    return SimulatedHardware(FAST_WS, **kw)


def _aim_at_object(env, sim, k=0):
    """Action at the true centre of the k-th object inside the workspace (test-side truth)."""
    ws = env.workspace
    inside = [p for p in sim.true_object_positions() if ws.contains(p[0], p[1])]
    i, j = ws.world_to_pixel(inside[k][0], inside[k][1])
    return torch.tensor(int(i) * ws.shape[1] + int(j))


def _spec_signature(env):
    sig = {}
    for name, spec in (("obs", env.observation_spec), ("done", env.full_done_spec)):
        for key, leaf in spec.items(include_nested=True, leaves_only=True):
            sig[(name, key)] = (tuple(leaf.shape), leaf.dtype)
    sig["action"] = (tuple(env.action_spec.shape), env.action_spec.dtype,
                     env.action_spec.space.n)
    sig["reward"] = (tuple(env.reward_spec.shape), env.reward_spec.dtype)
    return sig


def test_default_env_passes_check_env_specs_and_matches_sim():
    real = RealUR5Env()
    sim = SimUR5Env()
    try:
        check_env_specs(real)
        assert _spec_signature(real) == _spec_signature(sim)
        # check_env_specs verified real rollouts against real's specs; the specs match sim's
        fake_real, fake_sim = real.fake_tensordict(), sim.fake_tensordict()
        assert set(fake_real.keys(True, True)) == set(fake_sim.keys(True, True))
        for key in fake_sim.keys(True, True):
            assert fake_real[key].shape == fake_sim[key].shape
            assert fake_real[key].dtype == fake_sim[key].dtype
    finally:
        real.close()
        sim.close()


def test_fast_env_picks_binary_reward_and_is_quick():
    sim = _sim(num_objects=5)
    env = RealUR5Env.fast(hardware=sim, max_steps=None)
    td = env.reset()
    assert td["color_heightmap"].shape == (3, 64, 64) and int(td["object_count"]) == 5
    successes, t0 = 0, time.perf_counter()
    for _ in range(4):
        td["action"] = _aim_at_object(env, sim)
        out = env.step(td)
        nxt = out["next"]
        assert float(nxt["reward"]) in (0.0, 2000.0)
        assert float(nxt["reward"]) == 2000.0 * bool(nxt["suction_success"])
        # no ground truth reaches the env
        assert env.last_outcome.distance is None and env.last_outcome.clearance is None
        assert torch.isfinite(nxt["depth_heightmap"]).all()
        successes += bool(nxt["suction_success"])
        td = nxt
    per_pick = (time.perf_counter() - t0) / 4
    assert successes >= 3
    assert int(td["object_count"]) == 5 - successes
    assert per_pick < 0.5, per_pick  # target < 0.2 s; loose bound on a shared CPU
    env.close()
    with pytest.raises(ValueError, match="only a simulator knows"):
        RealUR5Env.fast(reward="clearance")  # refused before any hardware is built


def test_robot_reset_puts_objects_back():
    sim = _sim(num_objects=4)
    env = RealUR5Env.fast(hardware=sim, max_steps=None, seed=3)
    td = env.reset()
    picked = 0
    for _ in range(3):
        td["action"] = _aim_at_object(env, sim)
        td = env.step(td)["next"]
        picked += bool(td["suction_success"])
    assert picked >= 2 and int(td["object_count"]) == 4 - picked
    td = env.reset()
    assert int(td["object_count"]) == 4
    inside = [p for p in sim.true_object_positions() if env.workspace.contains(p[0], p[1])]
    assert len(inside) == 4  # physically back on the table, inside the workspace
    xy = np.array([p[:2] for p in inside])
    dists = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert dists.min() > 0.05  # not stacked on each other
    env.close()


def test_operator_reset_asks_and_waits():
    sim = _sim(num_objects=3)
    prompts = []
    env = RealUR5Env.fast(hardware=sim, reset=ResetOptions(mode="operator",
                                                         operator_prompt=prompts.append))
    td = env.reset()
    assert prompts == []  # nothing to put back yet
    td["action"] = _aim_at_object(env, sim)
    assert bool(env.step(td)["next", "suction_success"])
    env.reset()
    assert len(prompts) == 1 and "bin" in prompts[0]
    env.close()


def test_protective_stop_is_a_failed_flagged_transition_then_recovery():
    sim = _sim(reality_gap=RealityGap(protective_stop_prob=1.0), num_objects=3)
    env = RealUR5Env.fast(hardware=sim)
    td = env.reset()
    td["action"] = _aim_at_object(env, sim)
    nxt = env.step(td)["next"]
    assert not bool(nxt["suction_success"]) and float(nxt["reward"]) == 0.0
    assert bool(nxt["truncated"]) and bool(nxt["done"])
    assert env.protective_stop and env.last_outcome.protective_stop
    assert not env.backend.arm.is_protective_stopped()  # recovered
    assert np.allclose(env.backend.arm.get_tcp_pose()[:3], sim.home_pose[:3])
    env.close()


class _StuckArm(KinematicArm):
    """Protective-stops on every descent and never lets the stop be unlocked."""

    def __init__(self):
        super().__init__(home_pose=[0.3, -0.3, 0.4, np.pi, 0, 0])  # a verified-safe home

    def move_linear(self, pose, *, speed, acceleration, timeout=None):
        if self._pstop:
            raise ProtectiveStopError("still stopped")
        if pose[2] < self.get_tcp_pose()[2] - 0.05:
            self.trigger_protective_stop()
            raise ProtectiveStopError("collision")
        super().move_linear(pose, speed=speed, acceleration=acceleration, timeout=timeout)

    def recover_from_protective_stop(self, *, timeout=30.0):
        return False


class _NullGripper(GripperDriver):
    def activate(self, *, timeout=5.0):
        pass

    def grip(self, *, timeout=2.0):
        return False

    def release(self, *, timeout=2.0):
        pass

    def object_detected(self):
        return False


def _static_hardware(arm):
    cam = StaticCamera(center=(0.45, 0.0), heightmap_size=64, heightmap_resolution=0.007)
    calib = CameraCalibration(cam.T_base_camera, cam.intrinsics, cam.distortion)
    return HardwareSet(arm, _NullGripper(), cam, calib, num_objects=1)


def test_raises_after_n_failed_recoveries():
    env = RealUR5Env.fast(hardware=_static_hardware(_StuckArm()),
                          recovery=RecoveryOptions(max_attempts=2))
    td = env.reset()
    td["action"] = torch.tensor(32 * 64 + 32)
    with pytest.raises(RobotFaultError, match="after 2 attempts"):
        env.step(td)
    env.close()


def _reachable_arm_drivers(root):
    """Every ArmDriver reachable from ``root`` through attributes, not entering SafetyLayers."""
    seen, found, stack = set(), [], [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (str, bytes, int, float, np.ndarray,
                                                torch.Tensor, type)):
            continue
        seen.add(id(obj))
        if isinstance(obj, ArmDriver):
            found.append(obj)
            if isinstance(obj, SafetyLayer):
                continue
        if isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set)):
            stack.extend(obj)
        elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("csar_torchrl"):
            stack.extend(vars(obj).values())
    return found


def test_env_only_reaches_the_safety_wrapped_arm():
    sim = _sim(num_objects=2)
    env = RealUR5Env.fast(hardware=sim)
    arms = _reachable_arm_drivers(env)
    assert arms and all(isinstance(a, SafetyLayer) for a in arms)
    assert env.backend.arm is arms[0]
    env.close()


def test_safety_limits_that_refuse_the_workspace_fail_at_construction():
    sim = _sim(num_objects=2)
    tight = SafetyLimits(workspace_min=(0.3, -0.1, 0.0), workspace_max=(0.6, 0.1, 0.5))
    with pytest.raises(ValueError, match="safety limits refuse"):
        RealUR5Env.fast(hardware=sim, safety_limits=tight)
    sim.close()


def test_dry_run_sends_nothing():
    sim = _sim(num_objects=2)
    env = RealUR5Env.fast(hardware=sim, dry_run=True)
    moves0 = sim.arm.n_moves
    td = env.reset()
    td["action"] = _aim_at_object(env, sim)
    nxt = env.step(td)["next"]
    assert not bool(nxt["suction_success"])
    assert sim.arm.n_moves == moves0 and len(env.backend.arm.command_log) >= 4
    env.close()


def test_reality_gap_knob_changes_the_observation():
    frames = {}
    for scale in (0.0, 1.0):
        sim = _sim(reality_gap=scale, seed=5)
        frames[scale] = sim.camera.capture()
        if scale == 0.0:
            assert np.allclose(sim.calibration.T_base_camera, sim.T_base_camera_true)
            assert not np.any(frames[scale].distortion)
        else:
            err = np.linalg.norm(sim.calibration.T_base_camera[:3, 3]
                                 - sim.T_base_camera_true[:3, 3])
            assert err == pytest.approx(RealityGap().extrinsic_translation_error)  # 2 mm
            assert (frames[scale].depth == 0).mean() > (frames[0.0].depth == 0).mean()
        sim.close()


def test_env_loads_the_calibration_file(tmp_path):
    sim = _sim(num_objects=2)
    path = sim.calibration.save(tmp_path / "camera_calibration.json")
    env = RealUR5Env.fast(hardware=sim, calibration=str(path))
    assert np.allclose(env.backend.projector.T_base_camera, sim.calibration.T_base_camera)
    assert torch.isfinite(env.reset()["depth_heightmap"]).all()
    env.close()
    with pytest.raises(FileNotFoundError, match="csar-calibrate"):
        RealUR5Env.fast(hardware=_sim(num_objects=2), calibration=tmp_path / "missing.json")


# ---------------------------------------------------------------------- dry run, faults, home
SAFE_HOME = [0.3, -0.3, 0.4, np.pi, 0, 0]
CELL_LIMITS = SafetyLimits(workspace_min=(0.1, -0.5, 0.0), workspace_max=(0.8, 0.5, 0.6))


class _RecordingGripper(GripperDriver):
    """Records every call; ``fail`` maps a method name to the exception it raises."""

    def __init__(self, fail=None):
        self.calls, self.fail = [], dict(fail or {})

    def _call(self, name):
        self.calls.append(name)
        if name in self.fail:
            raise self.fail[name]

    def activate(self, *, timeout=5.0):
        self._call("activate")

    def grip(self, *, timeout=2.0):
        self._call("grip")
        return True

    def release(self, *, timeout=2.0):
        self._call("release")

    def object_detected(self):
        self._call("object_detected")
        return True


class _FaultyArm(KinematicArm):
    """A kinematic arm whose ``fail_at``-th move raises ``error`` (once, or from then on)."""

    def __init__(self, fail_at=None, error=None, *, keep_failing=False):
        super().__init__(home_pose=SAFE_HOME)
        self.fail_at, self.error, self.keep_failing = fail_at, error, keep_failing
        self.attempts = 0

    def move_linear(self, pose, *, speed, acceleration, timeout=None):
        self.attempts += 1
        if self.fail_at is not None and (self.attempts == self.fail_at or
                                         (self.keep_failing and self.attempts > self.fail_at)):
            raise self.error
        super().move_linear(pose, speed=speed, acceleration=acceleration, timeout=timeout)


def _hardware(arm, gripper):
    cam = StaticCamera(center=(0.45, 0.0), heightmap_size=64, heightmap_resolution=0.007)
    calib = CameraCalibration(cam.T_base_camera, cam.intrinsics, cam.distortion)
    return HardwareSet(arm, gripper, cam, calib, num_objects=1)


def _pick_once(env):
    td = env.reset()
    td["action"] = torch.tensor(32 * 64 + 32)
    return env.step(td)


def test_dry_run_over_an_arm_that_is_already_a_safety_layer_moves_nothing():
    raw, grip = KinematicArm(home_pose=SAFE_HOME), _RecordingGripper()
    live = SafetyLayer(raw, limits=CELL_LIMITS)
    env = RealUR5Env.fast(hardware=_hardware(live, grip), dry_run=True)
    for _ in range(3):
        _pick_once(env)
    assert raw.n_moves == 0 and grip.calls == []  # no move, no activate, no grip
    assert env.backend.arm.dry_run and len(env.backend.arm.command_log) >= 5
    assert not live.dry_run and live.n_sent == 0  # the caller's layer is left as it was
    env.close()


def test_safety_limits_conflicting_with_an_arm_safety_layer_raise():
    live = SafetyLayer(KinematicArm(home_pose=SAFE_HOME), limits=CELL_LIMITS)
    with pytest.raises(ValueError, match="other limits than safety_limits"):
        RealUR5Env.fast(hardware=_hardware(live, _RecordingGripper()),
                        safety_limits=live.limits.with_(margin=0.02))
    # equal limits are not a conflict
    env = RealUR5Env.fast(hardware=_hardware(live, _RecordingGripper()),
                          safety_limits=live.limits.with_())
    assert env.backend.arm is live
    env.close()


@pytest.mark.parametrize(
    "gripper_fail, arm_fail",
    [
        ({"grip": GripperError("EPick fault 0x0A")}, None),
        ({"object_detected": RuntimeError("socket closed")}, None),
        (None, (3, HardwareError("RTDE connection lost"))),  # the lift after the grip
    ],
)
def test_any_fault_during_a_pick_retreats_up_before_it_propagates(gripper_fail, arm_fail):
    fail_at, error = arm_fail if arm_fail else (None, None)
    arm = _FaultyArm(fail_at, error)
    grip = _RecordingGripper(gripper_fail)
    env = RealUR5Env.fast(hardware=_hardware(arm, grip))
    expected = type(error) if error is not None else type(next(iter(gripper_fail.values())))
    with pytest.raises(expected):
        _pick_once(env)
    z = arm.get_tcp_pose()[2]
    assert z >= env.backend.travel_height - 1e-6, z  # not left pressed on the table
    env.close()


def test_a_failed_retreat_is_noted_on_the_error():
    arm = _FaultyArm(2, HardwareError("RTDE connection lost"), keep_failing=True)
    env = RealUR5Env.fast(hardware=_hardware(arm, _RecordingGripper()))
    with pytest.raises(HardwareError) as exc:
        _pick_once(env)
    assert any("retreat to the travel height failed" in n for n in exc.value.__notes__)
    env.close()


def test_a_pose_left_by_a_fault_never_becomes_home():
    # a GripperError with the cup pressed on the table, the retreat fails too
    arm = _FaultyArm(3, HardwareError("RTDE connection lost"), keep_failing=True)
    grip = _RecordingGripper({"grip": GripperError("EPick fault")})
    env = RealUR5Env.fast(hardware=_hardware(arm, grip))
    with pytest.raises(GripperError):
        _pick_once(env)
    env.close()
    assert arm.get_tcp_pose()[2] < 0.1  # left low
    arm.fail_at = None
    with pytest.raises(ValueError, match="not a verified-safe home"):
        RealUR5Env.fast(hardware=_hardware(arm, _RecordingGripper()))  # rebuilt, no home_pose
    # the retreat height itself is not a home either
    arm2 = _FaultyArm(None, None)
    env2 = RealUR5Env.fast(hardware=_hardware(arm2, _RecordingGripper(
        {"grip": GripperError("EPick fault")})))
    with pytest.raises(GripperError):
        _pick_once(env2)
    env2.close()
    assert arm2.get_tcp_pose()[2] == pytest.approx(env2.backend.travel_height, abs=1e-6)
    with pytest.raises(ValueError, match="below the travel height"):
        RealUR5Env.fast(hardware=_hardware(arm2, _RecordingGripper()))
    # an explicit home is used as given
    hw = _hardware(arm2, _RecordingGripper())
    hw.home_pose = np.array(SAFE_HOME)
    env3 = RealUR5Env.fast(hardware=hw)
    assert np.allclose(env3.backend.home_pose, SAFE_HOME)
    env3.close()


# ------------------------------------------------------------------ the box is not grown (D2)
@pytest.mark.parametrize("home, bins, what", [
    ([2.5, -0.3, 0.4, np.pi, 0, 0], None, "home_pose"),  # a typo: x = 2.5 m
    (None, [(3.0, -3.0)], "bin slot 0"),
])
def test_a_home_or_bin_slot_outside_the_default_box_is_refused_not_fitted(home, bins, what):
    hw = _hardware(KinematicArm(home_pose=SAFE_HOME), _RecordingGripper())
    hw.home_pose = np.array(home if home is not None else SAFE_HOME)
    if bins is not None:
        hw.bin_slots = bins
    t0 = time.monotonic()
    with pytest.raises(ValueError, match=f"refuse the {what}.*never widened"):
        RealUR5Env.fast(hardware=hw)
    assert time.monotonic() - t0 < 5.0


def test_the_default_box_is_the_workspace_padded_and_refuses_a_far_move():
    env = RealUR5Env.fast(hardware=_hardware(KinematicArm(home_pose=SAFE_HOME),
                                             _RecordingGripper()))
    lim = env.backend.limits
    (x0, x1), (y0, y1), _ = env.workspace.bounds
    assert lim == SafetyLimits.around(env.workspace)
    assert lim.workspace_min[:2] == pytest.approx((x0 - 0.1, y0 - 0.2))
    assert lim.workspace_max[:2] == pytest.approx((x1 + 0.1, y1 + 0.2))
    with pytest.raises(UnsafeCommandError):
        env.backend.arm.move_linear([1.2, 0.0, 0.3, np.pi, 0, 0], speed=0.1, acceleration=0.5)
    env.close()


def test_around_takes_no_points_and_bounds_its_padding():
    with pytest.raises(TypeError):
        SafetyLimits.around(FAST_WS, points=[(2.5, 0.0)])
    for bad in [(0.1, 3.0), (float("nan"), 0.1), (-0.1, 0.1), (0.1,), "0.1", (True, 0.1)]:
        with pytest.raises(ValueError, match="padding"):
            SafetyLimits.around(FAST_WS, padding=bad)


@pytest.mark.parametrize("object_set, n", [("cubes", 10), ("novel", 10), ("cylinders", 15)])
def test_the_stand_in_declares_a_fixed_box_that_holds_its_bins(object_set, n):
    sim = _sim(num_objects=n, object_set=object_set)
    env = RealUR5Env.fast(hardware=sim)  # every bin slot checked against the declared box
    assert env.backend.limits == SafetyLimits.around(FAST_WS, padding=(0.1, 0.3))
    env.close()

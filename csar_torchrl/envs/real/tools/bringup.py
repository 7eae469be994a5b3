"""Bring-up checklist for a real cell (``csar-bringup``): stop at the first failure, say the fix.

The steps, in order (each assumes the ones before it passed):

==========================  ===================================================================
``connect``                 the arm driver connects; robot powered, brakes released (robot mode
                            RUNNING), normal/reduced safety mode, no protective or emergency
                            stop, control script running
``remote control``          e-Series (PolyScope >= 5.6): the pendant is in Remote Control mode
                            (Dashboard Server ``is in remote control``); a CB3 has no such mode
``tcp``                     the TCP the running control script uses (``getTCPOffset``) is the
                            one configured (the cup tip, not the flange)
``payload``                 the payload the controller uses (``getPayload``) is the configured
                            mass
``watchdog``                the driver's watchdog kicker runs and kicked within two periods
``gripper activation``      the gripper activates (``STA == 3`` for an EPick)
``test grip``               one grip + release cycle with what is (not) under the cup
``camera frames``           frames of the calibrated size, enough valid depth, a real image
``calibration residual``    the calibration file was made with this camera mode and its
                            reprojection residual is small
``dry-run episode``         a short episode of the real env with ``dry_run=True``: every arm
                            command is checked and logged, none is sent, the arm stays put
==========================  ===================================================================

:func:`run_checklist` runs them on driver objects (or zero-argument factories, so that a
driver that cannot be built fails its own step);
:func:`~csar_torchrl.envs.real.tools.bringup_cli.main` builds the drivers of a robot cell from
the command line. Checks that need the ur_rtde driver (remote control, payload,
watchdog) report "n/a" for other arms, e.g. the simulated-hardware set.

Examples:
    >>> from csar_torchrl.envs.heightmap import Workspace
    >>> from csar_torchrl.envs.real.simulated import SimulatedHardware
    >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
    >>> hw = SimulatedHardware(ws, camera_resolution=(320, 180), num_objects=3)
    >>> hw.calibration.reprojection_error_px = 0.3
    >>> results = run_checklist(arm=hw.arm, gripper=hw.gripper, camera=hw.camera,
    ...                         calibration=hw.calibration, dry_run_steps=0, log=None)
    >>> len(results), all(r.ok for r in results)
    (10, True)
    >>> hw.close()
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from csar_torchrl.envs.real.interfaces import (
    ArmDriver,
    GripperDriver,
    HardwareError,
    HardwareSet,
    RGBDCamera,
)

__all__ = ["CheckResult", "STEPS", "run_checklist"]

logger = logging.getLogger(__name__)

STEPS = ("connect", "remote control", "tcp", "payload", "watchdog", "gripper activation",
         "test grip", "camera frames", "calibration residual", "dry-run episode")


@dataclass
class CheckResult:
    """One step's outcome: ``ok``, what was seen (``detail``) and, on failure, the ``fix``."""

    name: str
    ok: bool
    detail: str
    fix: str = ""

    def __str__(self) -> str:
        text = f"[{' OK ' if self.ok else 'FAIL'}] {self.name}: {self.detail}"
        return text + (f"\n       fix: {self.fix}" if self.fix else "")


class _Failed(Exception):
    def __init__(self, detail: str, fix: str):
        super().__init__(detail)
        self.detail, self.fix = detail, fix


class _Checklist:
    def __init__(self, arm, gripper, camera, calibration, *, tcp_offset, payload_mass,
                 expect_object, grip_timeout, frames, min_valid_depth, max_residual_px,
                 env_factory, dry_run_steps, hardware_kwargs):
        self._sources = {"arm": arm, "gripper": gripper, "camera": camera}
        self._built: dict = {}
        self.calibration = calibration
        self.tcp_offset = None if tcp_offset is None else np.asarray(tcp_offset, np.float64)
        self.payload_mass = payload_mass
        self.expect_object = expect_object
        self.grip_timeout = float(grip_timeout)
        self.frames = int(frames)
        self.min_valid_depth = float(min_valid_depth)
        self.max_residual_px = float(max_residual_px)
        self.env_factory = env_factory
        self.dry_run_steps = int(dry_run_steps)
        self.hardware_kwargs = dict(hardware_kwargs)
        self.intrinsics = None

    def _driver(self, name: str, kind: type):
        if name not in self._built:
            src = self._sources[name]
            if not isinstance(src, kind) and callable(src):
                try:
                    src = src()
                except (HardwareError, ImportError, OSError, ValueError) as err:
                    raise _Failed(f"the {name} driver could not be created: {err}",
                                  _fix_from(err, f"check the {name}'s connection")) from err
            self._built[name] = src
        return self._built[name]

    def close(self) -> None:
        for part in ("gripper", "camera", "arm"):
            obj = self._built.get(part)
            if obj is not None and obj is not self._sources.get(part):  # built here
                try:
                    obj.close()
                except Exception:  # noqa: BLE001
                    logger.exception("closing the %s", part)

    # ------------------------------------------------------------------ arm
    def connect(self) -> str:
        arm = self._driver("arm", ArmDriver)
        try:
            st = arm.get_status()
        except HardwareError as err:
            raise _Failed(f"reading the arm's status failed: {err}",
                          _fix_from(err, "check the network to the controller")) from err
        if st.emergency_stopped:
            raise _Failed("the robot is emergency-stopped",
                          "release the emergency stop, then power on and release the brakes.")
        if st.protective_stopped:
            raise _Failed("the robot is protective-stopped",
                          "inspect the cause, then unlock the protective stop on the pendant.")
        if st.robot_mode != 7:
            raise _Failed(f"robot mode {st.robot_mode}, not 7 (RUNNING)",
                          "power the arm on and release the brakes on the pendant.")
        if st.safety_mode not in (1, 2):
            raise _Failed(f"safety mode {st.safety_mode}, not NORMAL (1) or REDUCED (2)",
                          "clear the safety condition shown on the pendant.")
        if not st.program_running:
            raise _Failed("the RTDE control script is not running",
                          "put the robot in Remote Control mode and restart this check "
                          "(the driver uploads the script when it connects).")
        pose = np.asarray(st.tcp_pose, np.float64)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise _Failed(f"the TCP pose reads {pose.tolist()}",
                          "the RTDE data is corrupt: reconnect and check the controller's log.")
        return f"robot mode RUNNING, safety mode {st.safety_mode}, script running, TCP at " \
               f"{np.round(pose[:3], 3).tolist()} m"

    def remote_control(self) -> str:
        dashboard = getattr(self._driver("arm", ArmDriver), "dashboard", None)
        if dashboard is None:
            return "n/a (not a ur_rtde arm)"
        try:
            if not dashboard.isConnected():
                dashboard.connect()
            version = str(dashboard.polyscopeVersion())
            major, minor = (int(v) for v in version.split(".")[:2])
            if major < 5:
                return f"n/a (PolyScope {version}: a CB3 has no remote-control mode)"
            remote = bool(dashboard.isInRemoteControl()) if (major, minor) >= (5, 6) else None
            mode = str(dashboard.robotmode())
        except (RuntimeError, ValueError) as err:
            raise _Failed(f"the Dashboard Server (port 29999) did not answer: {err}",
                          "check the network; on PolyScope >= 5.10 enable the Dashboard "
                          "Server under Settings > Security > Services.") from err
        if remote is False:
            raise _Failed(f"PolyScope {version} is in Local Control",
                          "switch the pendant to Remote Control (icon at the top right; enable "
                          "it under Settings > System > Remote Control first).")
        if "RUNNING" not in mode.upper():
            raise _Failed(f"the Dashboard Server reports {mode!r}",
                          "power the arm on and release the brakes.")
        return f"PolyScope {version}, " + ("remote control on" if remote else
                                            "remote control not reported before 5.6")

    def tcp(self) -> str:
        reported = self._driver("arm", ArmDriver).get_tcp_offset()
        if reported is None:
            raise _Failed("the arm driver cannot report its TCP",
                          "use a driver that reports the TCP (URRTDEArm: getTCPOffset) or give "
                          "SafetyLimits(tcp_offset=...); joint moves are refused otherwise.")
        reported = np.asarray(reported, np.float64)
        if self.tcp_offset is None:
            raise _Failed(f"the arm's TCP is {np.round(reported, 4).tolist()}; no expected TCP "
                          "given", "pass --tcp-offset x y z rx ry rz (the cup tip in the flange "
                          "frame, metres / radians).")
        err = np.abs(reported - self.tcp_offset)
        if not (np.all(err[:3] <= 1e-4) and np.all(err[3:] <= 1e-3)):
            raise _Failed(f"the control script uses TCP {np.round(reported, 4).tolist()}, "
                          f"expected {self.tcp_offset.tolist()}",
                          "give the driver tcp_offset= (set again after every script "
                          "re-upload) or correct --tcp-offset; with a wrong TCP every pick "
                          "is off by the difference.")
        return f"TCP {np.round(reported, 4).tolist()}"

    def payload(self) -> str:
        receive = getattr(self._driver("arm", ArmDriver), "receive", None)
        if receive is None or not hasattr(receive, "getPayload"):
            return "n/a (the arm driver does not report its payload)"
        mass = float(receive.getPayload())
        if self.payload_mass is None:
            return f"controller payload {mass:.3f} kg (not checked: no --payload-mass given)"
        if not abs(mass - float(self.payload_mass)) <= 0.05:
            raise _Failed(f"the controller uses a payload of {mass:.3f} kg, expected "
                          f"{self.payload_mass} kg", "give the driver payload=(mass, cog) "
                          "(csar-bringup --payload-mass/--payload-cog); a wrong payload "
                          "weakens the arm's collision detection.")
        return f"payload {mass:.3f} kg"

    def watchdog(self) -> str:
        arm = self._driver("arm", ArmDriver)
        if not hasattr(arm, "watchdog_alive"):
            return "n/a (not a ur_rtde arm)"
        if getattr(arm, "watchdog_frequency", None) is None:
            raise _Failed("the RTDE watchdog is off",
                          "build URRTDEArm with watchdog_frequency (default 10 Hz) so the robot "
                          "stops when this computer stops answering.")
        kicks, deadline = arm.kicks, time.monotonic() + 2.0 / arm.watchdog_frequency
        while arm.kicks == kicks and time.monotonic() < deadline:  # wait for a fresh kick
            time.sleep(0.01)
        if arm.kicks == kicks or not arm.watchdog_alive:
            raise _Failed("the watchdog kicker has not kicked within two periods",
                          "the driver's kicker thread stalled (a blocked call holding the "
                          "driver's lock, or an overloaded computer); restart the driver.")
        return f"kicked {arm.kicks} times at {arm.watchdog_frequency} Hz minimum"

    # ------------------------------------------------------------------ gripper
    def gripper_activation(self) -> str:
        gripper = self._driver("gripper", GripperDriver)
        try:
            gripper.activate(timeout=5.0)
        except HardwareError as err:
            raise _Failed(f"activation failed: {err}",
                          _fix_from(err, "check the gripper's power, air and cable")) from err
        return "activated"

    def test_grip(self) -> str:
        gripper = self._driver("gripper", GripperDriver)
        try:
            held = bool(gripper.grip(timeout=self.grip_timeout))
            gripper.release(timeout=2.0)
            after = bool(gripper.object_detected())
        except HardwareError as err:
            raise _Failed(f"grip/release failed: {err}",
                          _fix_from(err, "check the gripper's air supply")) from err
        if self.expect_object is True and not held:
            raise _Failed("no object was detected with an object under the cup",
                          "check the air supply and the cup, and the minimum vacuum (EPick "
                          "min_vacuum/FOR); hold a flat object against the cup and rerun.")
        if self.expect_object is False and held:
            raise _Failed("an object was reported with nothing under the cup",
                          "the vacuum sensor or threshold is wrong: raise the minimum vacuum "
                          "(EPick min_vacuum/FOR is on the 0-255 scale, lower = more vacuum).")
        if after:
            raise _Failed("the gripper still reports an object after release",
                          "check the blow-off / release pressure and the vacuum sensor.")
        return f"grip -> {'held' if held else 'no object'}, release -> free"

    # ------------------------------------------------------------------ camera
    def camera_frames(self) -> str:
        camera = self._driver("camera", RGBDCamera)
        k = camera.intrinsics
        fractions = []
        for i in range(self.frames):
            try:
                f = camera.capture()
            except HardwareError as err:
                raise _Failed(f"frame {i + 1} of {self.frames} failed: {err}",
                              _fix_from(err, "check the camera's USB 3 cable")) from err
            if f.color.shape != (k.height, k.width, 3) or f.depth.shape != (k.height, k.width):
                raise _Failed(f"frame {i + 1} is {f.color.shape} colour / {f.depth.shape} depth, "
                              f"the intrinsics say {k.height}x{k.width}",
                              "the driver's depth is not registered to colour; use its aligned "
                              "mode (Kinect transformed_depth, RealSense rs.align).")
            d = np.asarray(f.depth, np.float64)
            valid = np.isfinite(d) & (d > 0.05) & (d < 10.0)
            fractions.append(float(valid.mean()))
            if float(np.asarray(f.color, np.float64).std()) < 1.0:
                raise _Failed(f"frame {i + 1} has a constant colour image",
                              "remove the lens cap, check the lighting and the exposure.")
        worst = min(fractions)
        if worst < self.min_valid_depth:
            raise _Failed(f"only {worst:.0%} of the depth pixels are valid (need "
                          f"{self.min_valid_depth:.0%})",
                          "move the camera to 0.5-1.5 m above the table, avoid shiny/black "
                          "surfaces in view, and pick a depth mode that covers the workspace.")
        self.intrinsics = k
        return f"{self.frames} frames {k.width}x{k.height}, valid depth >= {worst:.0%}"

    def calibration_residual(self) -> str:
        from csar_torchrl.envs.real.calibration import CameraCalibration

        cal = self.calibration
        fix = ("recalibrate with this camera mode: `csar-calibrate board ...` or "
               "`csar-calibrate hand-eye ...` (README, Running on a real UR5).")
        try:
            if not isinstance(cal, CameraCalibration):
                cal = CameraCalibration.load(cal)
        except (FileNotFoundError, ValueError) as err:
            raise _Failed(str(err), fix) from err
        self.calibration = cal
        rms = cal.reprojection_error_px
        if rms is None or not np.isfinite(rms):
            raise _Failed(f"the calibration ({cal.method}) records no reprojection residual",
                          fix)
        if not rms <= self.max_residual_px:
            raise _Failed(f"reprojection residual {rms:.2f} px > {self.max_residual_px} px",
                          "a loose camera mount, a bent board or poor views: " + fix)
        k = self.intrinsics or self._driver("camera", RGBDCamera).intrinsics
        if cal.intrinsics is not None:
            ck = cal.intrinsics
            if (ck.width, ck.height) != (k.width, k.height) or not abs(ck.fx - k.fx) <= \
                    0.01 * k.fx:
                raise _Failed(f"the calibration was made at {ck.width}x{ck.height} (fx "
                              f"{ck.fx:.1f}), the camera runs {k.width}x{k.height} (fx "
                              f"{k.fx:.1f})", fix)
        return f"{cal.method} calibration, residual {rms:.2f} px"

    # ------------------------------------------------------------------ dry run
    def dry_run_episode(self) -> str:
        if self.dry_run_steps <= 0:
            return "skipped (dry_run_steps=0)"
        from csar_torchrl.envs.real.safety import UnsafeCommandError

        arm = self._driver("arm", ArmDriver)
        hw = HardwareSet(arm, self._driver("gripper", GripperDriver),
                         self._driver("camera", RGBDCamera), self.calibration,
                         **self.hardware_kwargs)
        before = np.asarray(arm.get_tcp_pose(), np.float64)
        try:
            env = self.env_factory(hw, self.dry_run_steps)
            try:
                td = env.reset()
                for _ in range(self.dry_run_steps):
                    td = env.rand_step(td)
                    if bool(td["next", "done"].any()):
                        break
                    td = td["next"]
                commands = len(getattr(env.backend.arm, "command_log", []))
            finally:
                backend = getattr(env, "backend", None)
                if backend is not None:  # the drivers stay open: the checklist closes them
                    backend.close = lambda: None
                env.close()
        except UnsafeCommandError as err:
            raise _Failed(f"the safety layer refused a planned command: {err}",
                          "check home pose, bin slots, workspace and calibration against the "
                          "cell: the planned motion leaves the safety limits.") from err
        except HardwareError as err:
            raise _Failed(f"the dry run failed: {err}", _fix_from(err, "see the error")) from err
        except ValueError as err:  # the env's own configuration checks (home pose, bins, ...)
            raise _Failed(f"the env could not be set up: {err}",
                          "give the cell's home pose and bin places (--home-pose, "
                          "--bin-slots) and check the workspace options.") from err
        after = np.asarray(arm.get_tcp_pose(), np.float64)
        if not np.all(np.abs(after[:3] - before[:3]) <= 1e-3):
            raise _Failed(f"the arm moved during a dry run ({before[:3]} -> {after[:3]})",
                          "STOP: a dry run must never move the arm; report this as a bug.")
        if commands == 0:
            raise _Failed("the dry-run episode planned no arm command",
                          "the env did not try a pick: check the heightmap (objects visible?) "
                          "and the calibration.")
        return f"{self.dry_run_steps} steps, {commands} arm commands checked and logged, " \
               "none sent"


def _fix_from(err: Exception, default: str) -> str:
    """Driver errors already say what to do; keep a generic fix for the others."""
    text = str(err)
    return "see the message above" if any(w in text for w in ("check", "Fix", "install")) \
        else default + "."


def _default_env_factory(**env_kwargs) -> Callable:
    def factory(hw: HardwareSet, steps: int):
        from csar_torchrl.envs.real.cell.backend_options import ResetOptions
        from csar_torchrl.envs.real.real_env import RealUR5Env

        kw = dict(dry_run=True, max_steps=steps, reset=ResetOptions(mode="none"))
        kw.update(env_kwargs)
        return RealUR5Env(hardware=hw, **kw)

    return factory


def run_checklist(
    *,
    arm,
    gripper,
    camera,
    calibration,
    tcp_offset: Sequence[float] | None = None,
    payload_mass: float | None = None,
    expect_object: bool | None = None,
    grip_timeout: float = 1.0,
    frames: int = 3,
    min_valid_depth: float = 0.5,
    max_residual_px: float = 1.0,
    env_factory: Callable | None = None,
    env_kwargs: dict | None = None,
    home_pose: Sequence[float] | None = None,
    bin_slots: Sequence | None = None,
    num_objects: int | None = None,
    dry_run_steps: int = 3,
    log: Callable[[str], None] | None = print,
) -> list[CheckResult]:
    """Run the bring-up checklist (:data:`STEPS`), stopping at the first failure.

    Keyword Args:
        arm, gripper, camera: drivers, or zero-argument factories (a factory that raises fails
            its step with the driver's own message).
        calibration: a :class:`~csar_torchrl.envs.real.calibration.CameraCalibration` or path.
        tcp_offset: the TCP the arm must use (default: the arm's own, if it reports one).
        payload_mass: the payload the controller must use (kg; None: not checked).
        expect_object: the test grip must hold (True), must not hold (False), or either (None).
        grip_timeout: seconds the test grip may take.
        frames: frames to capture; ``min_valid_depth``: the valid-depth fraction they need.
        max_residual_px: the largest acceptable calibration reprojection residual.
        env_factory: ``f(hardware_set, steps) -> env`` with ``dry_run=True`` (default:
            :class:`~csar_torchrl.envs.real.real_env.RealUR5Env` with ``env_kwargs``).
        home_pose: the cell's home pose, as in
            :class:`~csar_torchrl.envs.real.interfaces.HardwareSet`.
        bin_slots: the cell's bin slots, as in ``HardwareSet``.
        num_objects: the number of objects in the cell, as in ``HardwareSet``.
        dry_run_steps: steps of the dry-run episode (0 skips it).
        log: called with each result line (None: silent).

    Returns:
        the results so far; the last one is the failure, if any.
    """
    if tcp_offset is None:
        reported = None
        try:
            reported = arm.get_tcp_offset() if isinstance(arm, ArmDriver) else None
        except Exception:  # noqa: BLE001 - the tcp step reports it
            reported = None
        tcp_offset = reported
    checks = _Checklist(arm, gripper, camera, calibration, tcp_offset=tcp_offset,
                        payload_mass=payload_mass, expect_object=expect_object,
                        grip_timeout=grip_timeout, frames=frames,
                        min_valid_depth=min_valid_depth, max_residual_px=max_residual_px,
                        env_factory=env_factory or _default_env_factory(**(env_kwargs or {})),
                        dry_run_steps=dry_run_steps,
                        hardware_kwargs=dict(home_pose=home_pose, bin_slots=bin_slots,
                                             num_objects=num_objects))
    methods = (checks.connect, checks.remote_control, checks.tcp, checks.payload,
               checks.watchdog, checks.gripper_activation, checks.test_grip,
               checks.camera_frames, checks.calibration_residual, checks.dry_run_episode)
    results: list[CheckResult] = []
    try:
        for name, step in zip(STEPS, methods, strict=True):
            try:
                result = CheckResult(name, True, step())
            except _Failed as failed:
                result = CheckResult(name, False, failed.detail, failed.fix)
            results.append(result)
            if log is not None:
                log(str(result))
            if not result.ok:
                if log is not None:
                    log(f"stopped at the first failure (step {len(results)} of {len(STEPS)}).")
                break
        else:
            if log is not None:
                log(f"all {len(STEPS)} checks passed.")
    finally:
        checks.close()
    return results

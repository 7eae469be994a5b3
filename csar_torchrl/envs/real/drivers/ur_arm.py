"""Universal Robots arm driver over ``ur-rtde`` (``pip install csar_torchrl[ur]``).

ur_rtde facts this driver is built on (SDU Robotics' ur_rtde 1.6 C++ source, its Python
examples and API docs):

* ``RTDEControlInterface.moveL(pose, speed, acceleration, asynchronous)`` and ``moveJ(...)``
  **return False on failure** instead of raising; every result is checked here.
* An asynchronous move's progress is the controller's ``output_int_register_2``, read by
  ``getAsyncOperationProgressEx()`` (an ``AsyncOperationStatus``: running flag, progress,
  operation id, change count). The control script writes it one control cycle after the move
  was sent (8 ms on a CB3), so right after ``moveL(..., True)`` it still describes the previous
  move; ur_rtde's ``move_path_async_example`` first waits for ``isAsyncOperationRunning()``.
  Here the start counts once the register shows a running operation or a new operation id /
  change count (a move short enough to start and end between two polls).
* ``reuploadScript()`` stops a running script, sends the script and returns: it does not wait
  for the script to run (the constructor's own ``waitForProgramRunning`` does, for 5 s), and
  ``setTcp``, ``setPayload`` and ``setWatchdog`` are settings of the running program, so they
  are gone after any re-upload. Here every re-upload is followed by waiting until
  ``isProgramRunning()`` and then setting all three again.
* ``setWatchdog(min_frequency)`` + ``kickWatchdog()``: the control script stops the robot if not
  kicked at ``min_frequency``; a daemon thread kicks while this driver is alive. Nothing that can
  block (a synchronous ``stopL``/``stopJ`` decelerating the arm) runs while holding the lock the
  kicker needs: stops are sent with ``asynchronous=True`` and waited for outside the lock.
* ``RTDEReceiveInterface``: ``getActualTCPPose``, ``getActualQ``, ``getSafetyMode``,
  ``getRobotMode``, ``isProtectiveStopped``, ``isEmergencyStopped``,
  ``getSpeedScalingCombined`` (the pendant's speed slider times the runtime scaling; move
  timeouts are budgets of motion at 100 % and run slower while the slider is down).
* ``DashboardClient`` (port 29999): ``closeSafetyPopup()``, ``unlockProtectiveStop()`` (raises
  unless the Dashboard Server answers "Protective stop releasing"; the controller refuses the
  unlock until 5 s after the protective stop occurred).
* The constructors raise ``RuntimeError`` (no connection, registers in use, script not
  started); here they become a :class:`~csar_torchrl.envs.real.interfaces.HardwareError`
  saying what to check.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from csar_torchrl.envs.real.drivers._optional import require
from csar_torchrl.envs.real.interfaces import (
    ArmDriver,
    ArmMotionError,
    ArmStatus,
    HardwareError,
    ProtectiveStopError,
)

logger = logging.getLogger(__name__)

#: the controller refuses ``unlock protective stop`` earlier than this after the stop
UNLOCK_DELAY_S = 5.0
#: ur_rtde's own ``waitForProgramRunning`` gives the control script this long to start
SCRIPT_START_TIMEOUT_S = 5.0

_CONNECT_FIX = (
    "check that the robot at {ip} is powered on and reachable (ping it), the brakes are "
    "released, an e-Series is in Remote Control mode (pendant, top right), and no other RTDE "
    "client (a ROS driver, another script) holds the RTDE input registers"
)


_SCRIPT_FIX = ("check the network, that the robot is in Remote Control mode and that no other "
               "client took over the RTDE registers")


@contextlib.contextmanager
def _as_hardware_error(doing: str, fix: str):
    """ur_rtde and its sockets raise ``RuntimeError`` / ``OSError`` (``Operation canceled``
    from a peer that never answers); inside this block they become a
    :class:`~csar_torchrl.envs.real.interfaces.HardwareError` saying what was being done and
    what to check. The project's own errors pass unchanged."""
    try:
        yield
    except HardwareError:
        raise
    except (RuntimeError, OSError) as err:
        raise HardwareError(f"ur_rtde failed while {doing}: {err}. Fix: {fix}.") from err


class URRTDEArm(ArmDriver):
    """A UR arm (CB3 or e-Series) through ur_rtde.

    Args:
        robot_ip: the controller's IP address.

    Keyword Args:
        frequency: RTDE frequency (-1: the controller's default, 125/500 Hz).
        tcp_offset: TCP pose in the flange frame ``[x, y, z, rx, ry, rz]`` (set with ``setTcp``),
            e.g. the EPick + cup length along z. Set again after every script re-upload.
        payload: ``(mass_kg, [cx, cy, cz])`` (set with ``setPayload``; again after re-uploads).
        watchdog_frequency: minimum kick frequency in Hz (``None`` disables the watchdog).
        reach_tolerance: metres/radians a finished move may miss its target by.
        poll_interval: seconds between progress polls.
        move_start_timeout: seconds a sent move may take to show up in the progress register.
        min_speed_scaling: the slowest pendant slider a move timeout stretches for (a move
            timeout ``t`` never waits longer than ``t / min_speed_scaling`` of wall time).
        stop_deceleration: the deceleration of ``stopL``/``stopJ`` (m/s^2, rad/s^2).
        control, receive, dashboard: pre-built ur_rtde objects (tests, shared connections).
        clock: the monotonic clock every timeout, the unlock delay and the watchdog's last kick
            are measured on.
        sleep: waits between polls (seconds); a test passes a fake clock's ``sleep``.
        watchdog_thread: start the daemon thread that kicks the watchdog; False leaves the
            kicking to the caller (:meth:`kick_watchdog`), e.g. a test on a fake clock.

    Examples:
        >>> arm = URRTDEArm("192.168.1.10", tcp_offset=[0, 0, 0.15, 0, 0, 0])  # doctest: +SKIP
    """

    def __init__(
        self,
        robot_ip: str | None = None,
        *,
        frequency: float = -1.0,
        tcp_offset=None,
        payload=None,
        watchdog_frequency: float | None = 10.0,
        reach_tolerance: float = 0.005,
        poll_interval: float = 0.008,
        move_start_timeout: float = 1.0,
        min_speed_scaling: float = 0.05,
        stop_deceleration: float = 2.0,
        control=None,
        receive=None,
        dashboard=None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        watchdog_thread: bool = True,
    ):
        if control is None or receive is None or dashboard is None:
            if robot_ip is None:
                raise ValueError("URRTDEArm needs robot_ip (or control=, receive=, dashboard=).")
        if not 0.0 < float(min_speed_scaling) <= 1.0:
            raise ValueError(f"min_speed_scaling must be in (0, 1], got {min_speed_scaling}.")
        self.robot_ip = robot_ip
        self._clock, self._sleep = clock, sleep
        built = []
        try:
            if receive is None:
                receive = self._construct("rtde_receive", "RTDEReceiveInterface", robot_ip,
                                          frequency)
                built.append(receive)
            if control is None:
                control = self._construct("rtde_control", "RTDEControlInterface", robot_ip,
                                          frequency)
                built.append(control)
            if dashboard is None:
                dashboard = require("dashboard_client").DashboardClient(robot_ip)
        except Exception:
            for obj in built:
                _quiet(getattr(obj, "disconnect", None))
            raise
        self.control, self.receive, self.dashboard = control, receive, dashboard
        self.tcp_offset = None if tcp_offset is None else [float(v) for v in tcp_offset]
        if payload is not None:
            mass, cog = payload
            payload = (float(mass), [float(v) for v in cog])
        self.payload = payload
        self.watchdog_frequency = float(watchdog_frequency) if watchdog_frequency else None
        self.reach_tolerance = float(reach_tolerance)
        self.poll_interval = float(poll_interval)
        self.move_start_timeout = float(move_start_timeout)
        self.min_speed_scaling = float(min_speed_scaling)
        self.stop_deceleration = float(stop_deceleration)
        self._lock = threading.RLock()
        self._pstop_seen_at: float | None = None
        self.kicks = 0
        self.last_kick: float | None = None
        self._apply_program_settings()
        self._stop_kicker = threading.Event()
        self._kicker: threading.Thread | None = None
        if self.watchdog_frequency and watchdog_thread:
            self._kick_period = 0.5 / self.watchdog_frequency
            self._kicker = threading.Thread(target=self._kick_loop, name="ur-watchdog",
                                            daemon=True)
            self._kicker.start()

    # ------------------------------------------------------------------ connection
    def _construct(self, module: str, cls: str, robot_ip: str, frequency: float):
        ctor = getattr(require(module), cls)
        try:
            return ctor(robot_ip, frequency)
        except RuntimeError as err:
            raise HardwareError(
                f"ur_rtde {cls}({robot_ip!r}) failed: {err}. Fix: "
                + _CONNECT_FIX.format(ip=robot_ip) + "."
            ) from err

    def _apply_program_settings(self) -> None:
        """``setTcp``, ``setPayload``, ``setWatchdog``: settings of the running control script,
        applied at start and after every re-upload."""
        with self._lock, _as_hardware_error("setting TCP, payload and watchdog", _SCRIPT_FIX):
            if self.tcp_offset is not None and self.control.setTcp(self.tcp_offset) is False:
                raise HardwareError("ur_rtde setTcp() returned False; check the TCP offset.")
            if self.payload is not None:
                if self.control.setPayload(self.payload[0], self.payload[1]) is False:
                    raise HardwareError(
                        "ur_rtde setPayload() returned False; check mass and CoG.")
            if self.watchdog_frequency and \
                    self.control.setWatchdog(self.watchdog_frequency) is False:
                raise HardwareError("ur_rtde setWatchdog() returned False.")

    def _reupload_and_wait(self, timeout: float = SCRIPT_START_TIMEOUT_S) -> bool:
        """Re-upload the control script, wait until it runs, set TCP/payload/watchdog again."""
        with self._lock, _as_hardware_error("re-uploading the control script", _SCRIPT_FIX):
            if self.control.reuploadScript() is False:
                return False
        deadline = self._clock() + timeout
        while not self.control.isProgramRunning():
            if self._clock() > deadline:
                return False
            self._sleep(0.01)
        self._apply_program_settings()
        return True

    # ------------------------------------------------------------------ watchdog
    def kick_watchdog(self) -> None:
        """``kickWatchdog()`` once, under the lock; counts it and notes when (on the clock)."""
        with self._lock:
            self.control.kickWatchdog()
        self.kicks += 1
        self.last_kick = self._clock()

    def _kick_loop(self):
        while not self._stop_kicker.wait(self._kick_period):
            try:
                self.kick_watchdog()
            except Exception:  # noqa: BLE001 - keep kicking; the robot stops if we cannot
                logger.exception("kickWatchdog failed")

    @property
    def watchdog_alive(self) -> bool:
        """True when the watchdog has been kicked within two watchdog periods (and the kicker
        thread, where this driver started one, still runs)."""
        if not self.watchdog_frequency or self.last_kick is None:
            return False
        if self._kicker is not None and not self._kicker.is_alive():
            return False
        return self._clock() - self.last_kick <= 2.0 / self.watchdog_frequency

    # ------------------------------------------------------------------ status
    def get_tcp_pose(self) -> np.ndarray:
        """``getActualTCPPose()``."""
        return np.asarray(self.receive.getActualTCPPose(), dtype=np.float64)

    def get_joint_positions(self) -> np.ndarray:
        """``getActualQ()``."""
        return np.asarray(self.receive.getActualQ(), dtype=np.float64)

    def get_tcp_offset(self) -> np.ndarray | None:
        """``getTCPOffset()``: the TCP the running control script uses."""
        with self._lock:
            return np.asarray(self.control.getTCPOffset(), dtype=np.float64)

    def get_status(self) -> ArmStatus:
        """Safety mode, robot mode, program running, protective / emergency stop."""
        pstop = self.is_protective_stopped()
        return ArmStatus(
            tcp_pose=self.get_tcp_pose(),
            joint_positions=self.get_joint_positions(),
            safety_mode=int(self.receive.getSafetyMode()),
            robot_mode=int(self.receive.getRobotMode()),
            program_running=bool(self.control.isProgramRunning()),
            protective_stopped=pstop,
            emergency_stopped=bool(self.receive.isEmergencyStopped()),
        )

    def is_protective_stopped(self) -> bool:
        """``isProtectiveStopped()`` (remembers when it was first seen, for the unlock delay)."""
        pstop = bool(self.receive.isProtectiveStopped())
        if pstop and self._pstop_seen_at is None:
            self._pstop_seen_at = self._clock()
        return pstop

    def speed_scaling(self) -> float:
        """``getSpeedScalingCombined()`` clipped to [0, 1] (1.0 if unreadable or not finite)."""
        try:
            s = float(self.receive.getSpeedScalingCombined())
        except Exception:  # noqa: BLE001 - a missing reading must not stop a move
            return 1.0
        return min(max(s, 0.0), 1.0) if np.isfinite(s) else 1.0

    def _ensure_ready(self, what: str) -> None:
        if self.is_protective_stopped():
            raise ProtectiveStopError(f"{what}: the robot is protective-stopped.")
        if bool(self.receive.isEmergencyStopped()):
            raise ArmMotionError(f"{what}: the robot is emergency-stopped; release the e-stop.")
        if not self.control.isProgramRunning():
            logger.warning("RTDE control script not running; re-uploading it")
            if not self._reupload_and_wait():
                raise ArmMotionError(
                    f"{what}: the RTDE control script is not running and did not start again "
                    f"within {SCRIPT_START_TIMEOUT_S} s of a re-upload; put the robot in remote "
                    "control mode, release the brakes and check the network."
                )

    # ------------------------------------------------------------------ moves
    def _progress(self):
        with self._lock:
            return self.control.getAsyncOperationProgressEx()

    def _run_move(self, kind: str, target, speed, acceleration, timeout) -> None:
        target = [float(v) for v in target]
        timeout = float(timeout if timeout is not None else 30.0)
        self._ensure_ready(kind)  # may wait for a re-upload: not under the lock
        with self._lock, _as_hardware_error(f"sending {kind}", _SCRIPT_FIX):
            before = self.control.getAsyncOperationProgressEx()
            move = self.control.moveL if kind == "moveL" else self.control.moveJ
            ok = move(target, float(speed), float(acceleration), True)
        if ok is not True:
            if self.is_protective_stopped():
                raise ProtectiveStopError(f"{kind} refused: protective stop.")
            raise ArmMotionError(
                f"ur_rtde {kind}({np.round(target, 4).tolist()}) returned {ok!r} (target "
                "unreachable, outside the robot's safety limits, or the script stopped)."
            )
        self._wait_started(kind, before)
        self._wait_finished(kind, timeout)
        if self.is_protective_stopped():
            raise ProtectiveStopError(f"protective stop at the end of {kind}.")
        actual = self.get_tcp_pose()[:3] if kind == "moveL" else self.get_joint_positions()
        goal = np.asarray(target[:3] if kind == "moveL" else target)
        err = float(np.max(np.abs(actual - goal)))
        if not err <= self.reach_tolerance:
            raise ArmMotionError(
                f"{kind} finished {err:.4f} away from its target (tolerance "
                f"{self.reach_tolerance}); the move was interrupted."
            )

    def _check_alive(self, kind: str) -> None:
        if self.is_protective_stopped():
            raise ProtectiveStopError(f"protective stop during {kind}.")
        if not self.control.isProgramRunning():
            raise ArmMotionError(
                f"the RTDE control script stopped during {kind} (a stop on the pendant, a "
                "watchdog or safety stop, or a lost connection); check the pendant's log."
            )

    def _wait_started(self, kind: str, before) -> None:
        """Until the progress register shows this move (running, or a new operation)."""
        t0 = self._clock()
        while True:
            status = self._progress()
            if status.isAsyncOperationRunning() or status.value() != before.value():
                return
            self._check_alive(kind)
            if self._clock() - t0 > self.move_start_timeout:
                raise ArmMotionError(
                    f"{kind} was accepted but never showed up in the async progress register "
                    f"within {self.move_start_timeout} s; the control script is not executing "
                    "commands (check the pendant)."
                )
            self._sleep(self.poll_interval)

    def _wait_finished(self, kind: str, timeout: float) -> None:
        """Until the register shows no running operation. ``timeout`` is a budget of motion at
        100 % speed: it is spent at the pendant's combined speed scaling, and the wall time
        never exceeds ``timeout / min_speed_scaling``."""
        t_prev = t0 = self._clock()
        spent = 0.0
        while True:
            self._sleep(self.poll_interval)
            self._check_alive(kind)
            if not self._progress().isAsyncOperationRunning():
                return
            now = self._clock()
            spent += (now - t_prev) * self.speed_scaling()
            t_prev = now
            if spent > timeout or now - t0 > timeout / self.min_speed_scaling:
                self._stop(kind)
                raise ArmMotionError(
                    f"{kind} did not finish within {timeout} s of motion at 100 % speed "
                    f"({now - t0:.1f} s of wall time at the pendant's speed scaling); stopped."
                )

    def move_linear(self, pose, *, speed, acceleration, timeout=None) -> None:
        """``moveL`` with result, start, script, timeout and protective-stop checks."""
        self._run_move("moveL", pose, speed, acceleration, timeout)

    def move_joint(self, q, *, speed, acceleration, timeout=None) -> None:
        """``moveJ`` with result, start, script, timeout and protective-stop checks."""
        self._run_move("moveJ", q, speed, acceleration, timeout)

    def _stop(self, kind: str = "moveL", *, wait: float = 5.0) -> None:
        """Send ``stopL``/``stopJ`` asynchronously under the lock, then wait outside it until
        no operation runs, so the watchdog kicker is never starved."""
        fn = self.control.stopJ if kind == "moveJ" else self.control.stopL
        try:
            with self._lock:
                fn(self.stop_deceleration, True)
        except TypeError:  # an ur_rtde without asynchronous stops: never block under the lock
            fn(self.stop_deceleration)
        deadline = self._clock() + wait
        while self._clock() < deadline:
            try:
                if not self._progress().isAsyncOperationRunning():
                    return
            except Exception:  # noqa: BLE001 - best effort while stopping
                return
            self._sleep(self.poll_interval)
        logger.warning("%s: the arm still reports a running operation %.1f s after stop",
                       kind, wait)

    def stop(self) -> None:
        """Decelerate and stop (``stopL``, asynchronous; waited for outside the lock)."""
        self._stop("moveL")

    # ------------------------------------------------------------------ recovery
    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        """Wait until the controller allows it (5 s), close the popup, unlock, re-upload the
        script if it stopped and set TCP/payload/watchdog again. True only when the arm is out
        of the protective stop **and** its control script runs with those settings."""
        if not self.is_protective_stopped():
            if self.control.isProgramRunning():
                return True
            return self._reupload_and_wait()
        deadline = self._clock() + timeout
        with _as_hardware_error(
            "connecting to the UR Dashboard Server (port 29999) to unlock the protective stop",
            "check that the controller is on the network and its Dashboard Server answers "
            "(an e-Series in Remote Control mode); unlock the stop on the pendant meanwhile",
        ):
            if not self.dashboard.isConnected():
                self.dashboard.connect()
        while self._clock() < deadline:
            since = self._clock() - (self._pstop_seen_at or self._clock())
            if since < UNLOCK_DELAY_S:
                self._sleep(min(UNLOCK_DELAY_S - since, max(0.0, deadline - self._clock())))
                continue
            try:
                self.dashboard.closeSafetyPopup()
                self.dashboard.unlockProtectiveStop()
            except Exception as err:  # noqa: BLE001 - ur_rtde raises on an unexpected reply
                logger.warning("unlockProtectiveStop failed: %s", err)
                self._sleep(min(1.0, max(0.0, deadline - self._clock())))
                continue
            t_unlock = self._clock()
            while self._clock() - t_unlock < 3.0 and self.is_protective_stopped():
                self._sleep(0.05)
            if self.is_protective_stopped():
                continue
            self._pstop_seen_at = None
            if self.control.isProgramRunning():
                return True
            remaining = max(0.5, deadline - self._clock())
            return self._reupload_and_wait(min(SCRIPT_START_TIMEOUT_S, remaining))
        return False

    def close(self) -> None:
        """Stop the watchdog thread and the control script; disconnect."""
        self._stop_kicker.set()
        if self._kicker is not None:
            self._kicker.join(1.0)
        for fn in (
            getattr(self.control, "stopScript", None),
            getattr(self.control, "disconnect", None),
            getattr(self.receive, "disconnect", None),
            getattr(self.dashboard, "disconnect", None),
        ):
            _quiet(fn)


def _quiet(fn) -> None:
    if fn is None:
        return
    try:
        fn()
    except Exception:  # noqa: BLE001
        logger.exception("closing ur_rtde")

"""Universal Robots arm driver over ``ur-rtde`` (``pip install csar_torchrl[ur]``).

ur_rtde facts this driver is built on (SDU Robotics' ur_rtde API):

* ``RTDEControlInterface.moveL(pose, speed=0.25, acceleration=1.2, asynchronous=False)`` and
  ``moveJ(q, speed=1.05, acceleration=1.4, asynchronous=False)`` **return False on failure**
  instead of raising; every result is checked here. Moves are sent asynchronously and polled
  with ``getAsyncOperationProgress()`` (< 0 once done) so that a timeout can ``stopL``/``stopJ``.
* ``setWatchdog(min_frequency)`` + ``kickWatchdog()``: the control script stops the robot if not
  kicked at ``min_frequency``; a daemon thread kicks while this driver is alive.
* ``RTDEReceiveInterface``: ``getActualTCPPose``, ``getActualQ``, ``getSafetyMode``,
  ``getRobotMode``, ``isProtectiveStopped``, ``isEmergencyStopped``.
* ``DashboardClient`` (port 29999): ``closeSafetyPopup()``, ``unlockProtectiveStop()`` — the
  controller refuses the unlock until 5 s after the protective stop occurred — then the control
  script is re-uploaded with ``reuploadScript()``.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from csar_torchrl.envs.real._optional import require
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


class URRTDEArm(ArmDriver):
    """A UR arm (CB3 or e-Series) through ur_rtde.

    Args:
        robot_ip: the controller's IP address.

    Keyword Args:
        frequency: RTDE frequency (-1: the controller's default, 125/500 Hz).
        tcp_offset: TCP pose in the flange frame ``[x, y, z, rx, ry, rz]`` (set with ``setTcp``),
            e.g. the EPick + cup length along z.
        payload: ``(mass_kg, [cx, cy, cz])`` (set with ``setPayload``).
        watchdog_frequency: minimum kick frequency in Hz (``None`` disables the watchdog).
        reach_tolerance: metres/radians a finished move may miss its target by.
        control, receive, dashboard: pre-built ur_rtde objects (tests, shared connections).

    Examples:
        >>> arm = URRTDEArm("192.168.1.10")  # doctest: +SKIP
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
        control=None,
        receive=None,
        dashboard=None,
    ):
        if control is None or receive is None or dashboard is None:
            if robot_ip is None:
                raise ValueError("URRTDEArm needs robot_ip (or control=, receive=, dashboard=).")
        if control is None:
            control = require("rtde_control").RTDEControlInterface(robot_ip, frequency)
        if receive is None:
            receive = require("rtde_receive").RTDEReceiveInterface(robot_ip, frequency)
        if dashboard is None:
            dashboard = require("dashboard_client").DashboardClient(robot_ip)
        self.control, self.receive, self.dashboard = control, receive, dashboard
        self.robot_ip = robot_ip
        self.reach_tolerance = float(reach_tolerance)
        self.poll_interval = float(poll_interval)
        self._lock = threading.RLock()
        self._pstop_seen_at: float | None = None
        if tcp_offset is not None and self.control.setTcp(list(map(float, tcp_offset))) is False:
            raise HardwareError("ur_rtde setTcp() returned False; check the TCP offset.")
        if payload is not None:
            mass, cog = payload
            if self.control.setPayload(float(mass), list(map(float, cog))) is False:
                raise HardwareError("ur_rtde setPayload() returned False; check mass and CoG.")
        self._stop_kicker = threading.Event()
        self._kicker: threading.Thread | None = None
        if watchdog_frequency:
            if self.control.setWatchdog(float(watchdog_frequency)) is False:
                raise HardwareError("ur_rtde setWatchdog() returned False.")
            self._kick_period = 0.5 / float(watchdog_frequency)
            self._kicker = threading.Thread(target=self._kick_loop, name="ur-watchdog",
                                            daemon=True)
            self._kicker.start()

    # ------------------------------------------------------------------ watchdog
    def _kick_loop(self):
        while not self._stop_kicker.wait(self._kick_period):
            try:
                with self._lock:
                    self.control.kickWatchdog()
            except Exception:  # noqa: BLE001 - keep kicking; the robot stops if we cannot
                logger.exception("kickWatchdog failed")

    # ------------------------------------------------------------------ status
    def get_tcp_pose(self) -> np.ndarray:
        """``getActualTCPPose()``."""
        return np.asarray(self.receive.getActualTCPPose(), dtype=np.float64)

    def get_joint_positions(self) -> np.ndarray:
        """``getActualQ()``."""
        return np.asarray(self.receive.getActualQ(), dtype=np.float64)

    def get_status(self) -> ArmStatus:
        """Safety mode, robot mode, program running, protective / emergency stop."""
        pstop = bool(self.receive.isProtectiveStopped())
        if pstop and self._pstop_seen_at is None:
            self._pstop_seen_at = time.monotonic()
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
            self._pstop_seen_at = time.monotonic()
        return pstop

    def _ensure_ready(self, what: str) -> None:
        if self.is_protective_stopped():
            raise ProtectiveStopError(f"{what}: the robot is protective-stopped.")
        if bool(self.receive.isEmergencyStopped()):
            raise ArmMotionError(f"{what}: the robot is emergency-stopped; release the e-stop.")
        if not self.control.isProgramRunning():
            logger.warning("RTDE control script not running; re-uploading it")
            if self.control.reuploadScript() is False or not self.control.isProgramRunning():
                raise ArmMotionError(
                    f"{what}: the RTDE control script is not running and could not be "
                    "re-uploaded; put the robot in remote control mode and check the network."
                )

    # ------------------------------------------------------------------ moves
    def _run_move(self, kind: str, target, speed, acceleration, timeout) -> None:
        target = [float(v) for v in target]
        with self._lock:
            self._ensure_ready(kind)
            if kind == "moveL":
                ok = self.control.moveL(target, float(speed), float(acceleration), True)
            else:
                ok = self.control.moveJ(target, float(speed), float(acceleration), True)
        if ok is False:
            if self.is_protective_stopped():
                raise ProtectiveStopError(f"{kind} refused: protective stop.")
            raise ArmMotionError(
                f"ur_rtde {kind}({np.round(target, 4).tolist()}) returned False (target "
                "unreachable, outside the robot's safety limits, or the script stopped)."
            )
        deadline = time.monotonic() + float(timeout if timeout is not None else 30.0)
        while True:
            time.sleep(self.poll_interval)
            if self.is_protective_stopped():
                raise ProtectiveStopError(f"protective stop during {kind}.")
            with self._lock:
                progress = self.control.getAsyncOperationProgress()
            if progress < 0:
                break
            if time.monotonic() > deadline:
                with self._lock:
                    (self.control.stopL if kind == "moveL" else self.control.stopJ)(2.0)
                raise ArmMotionError(f"{kind} did not finish within {timeout} s; stopped.")
        if self.is_protective_stopped():
            raise ProtectiveStopError(f"protective stop at the end of {kind}.")
        actual = self.get_tcp_pose()[:3] if kind == "moveL" else self.get_joint_positions()
        goal = np.asarray(target[:3] if kind == "moveL" else target)
        err = float(np.max(np.abs(actual - goal)))
        if err > self.reach_tolerance:
            raise ArmMotionError(
                f"{kind} finished {err:.4f} away from its target (tolerance "
                f"{self.reach_tolerance}); the move was interrupted."
            )

    def move_linear(self, pose, *, speed, acceleration, timeout=None) -> None:
        """``moveL`` with result, timeout and protective-stop checks."""
        self._run_move("moveL", pose, speed, acceleration, timeout)

    def move_joint(self, q, *, speed, acceleration, timeout=None) -> None:
        """``moveJ`` with result, timeout and protective-stop checks."""
        self._run_move("moveJ", q, speed, acceleration, timeout)

    def stop(self) -> None:
        """``stopL`` (decelerate)."""
        with self._lock:
            self.control.stopL(2.0)

    # ------------------------------------------------------------------ recovery
    def recover_from_protective_stop(self, *, timeout: float = 30.0) -> bool:
        """Wait until the controller allows it (5 s), close the popup, unlock, re-upload."""
        if not self.is_protective_stopped():
            return True
        deadline = time.monotonic() + timeout
        if not self.dashboard.isConnected():
            self.dashboard.connect()
        while time.monotonic() < deadline:
            since = time.monotonic() - (self._pstop_seen_at or time.monotonic())
            if since < UNLOCK_DELAY_S:
                time.sleep(min(UNLOCK_DELAY_S - since, max(0.0, deadline - time.monotonic())))
                continue
            try:
                self.dashboard.closeSafetyPopup()
                self.dashboard.unlockProtectiveStop()
            except Exception as err:  # noqa: BLE001 - ur_rtde raises on an unexpected reply
                logger.warning("unlockProtectiveStop failed: %s", err)
                time.sleep(1.0)
                continue
            t_unlock = time.monotonic()
            while time.monotonic() - t_unlock < 3.0 and self.is_protective_stopped():
                time.sleep(0.05)
            if not self.is_protective_stopped():
                self._pstop_seen_at = None
                with self._lock:
                    if not self.control.isProgramRunning():
                        self.control.reuploadScript()
                return bool(self.control.isProgramRunning())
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
            if fn is not None:
                try:
                    fn()
                except Exception:  # noqa: BLE001
                    logger.exception("closing ur_rtde")

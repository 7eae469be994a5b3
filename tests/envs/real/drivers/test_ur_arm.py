"""URRTDEArm against ur_rtde's REAL ``DashboardClient`` talking to a fake Dashboard Server on
loopback, and a fake RTDE controller written from ur_rtde's documented behaviour.

Sources of each fake behaviour:

* Dashboard Server (:class:`FakeDashboardServer`): Universal Robots' "Dashboard Server"
  documentation (CB3 and e-Series): the welcome line ``Connected: Universal Robots Dashboard
  Server``; ``PolyscopeVersion`` -> ``URSoftware 5.11.1.108318 (Jun 14 2021)``; ``is in remote
  control`` -> ``true``/``false`` (PolyScope >= 5.6); ``robotmode`` -> ``Robotmode: RUNNING``;
  ``safetystatus`` -> ``Safetystatus: PROTECTIVE_STOP``; ``close safety popup`` -> ``closing
  safety popup``; ``unlock protective stop`` -> ``Protective stop releasing`` or, within 5 s of
  the stop, ``Cannot unlock protective stop until 5s after occurrence. Always inspect cause of
  protective stop before unlocking``; anything else -> ``could not understand: '...'``. Every
  reply is one line (ur_rtde's ``DashboardClient::receive`` reads up to ``\\n``).
* RTDE controller (:class:`FakeURController`), from ur_rtde's C++ source and examples:
  the async progress is ``output_int_register_2`` as an ``AsyncOperationStatus`` (the real
  ``rtde_control.AsyncOperationStatus`` class decodes it here: bit 15 running, bits 0-14
  progress, 16-23 change count, 24-30 operation id), written by the control script one control
  cycle (8 ms at 125 Hz) after a move was sent (``move_path_async_example.py`` waits for
  ``isAsyncOperationRunning()`` before polling for the end); ``moveL``/``moveJ`` return False
  when the script does not run; ``reuploadScript()`` stops a running script, sends the script and
  returns True without waiting for it to run (``rtde_control_interface.cpp``); a freshly started
  script has no TCP offset, default payload and no watchdog (they are set by commands to the
  running script: ``setTcp``/``setPayload``/``setWatchdog``); the watchdog stops the control when
  not kicked at its minimum frequency (``setWatchdog`` docstring); a protective stop stops the
  control script ("In the event of an error, this function [reuploadScript] can be used to
  resume operation"); ``stopL(a, asynchronous=False)`` blocks until the arm has decelerated;
  ``getSpeedScalingCombined()`` is the slider times the runtime scaling, and motion runs that
  much slower.
"""

from __future__ import annotations

import socket
import socketserver
import threading
import time

import dashboard_client  # ur-rtde (dev extra): the real DashboardClient and AsyncOperationStatus
import numpy as np
import pytest
import rtde_control

import csar_torchrl.envs.real.drivers.ur_arm as ur_arm
from csar_torchrl.envs.real.drivers.ur_arm import URRTDEArm
from csar_torchrl.envs.real.interfaces import (
    ArmMotionError,
    HardwareError,
    ProtectiveStopError,
)
from tests.fake_clock import FakeClock

HOME_POSE = [0.45, 0.0, 0.3, np.pi, 0.0, 0.0]


# ---------------------------------------------------------------------------- RTDE controller
class FakeURController:
    """Controller state, advanced by a thread every ``cycle`` seconds (see the module docstring
    for the source of each behaviour)."""

    def __init__(self, *, cycle: float = 0.008, script_start_delay: float = 0.05,
                 stop_time: float = 0.3, unlock_delay: float = 0.1):
        self.cycle, self.script_start_delay = cycle, script_start_delay
        self.stop_time, self.unlock_delay = stop_time, unlock_delay
        self.pose = list(HOME_POSE)
        self.q = [np.pi, -1.5, 1.5, -1.5, -1.5, 0.0]
        self.running = True
        self.pstop_at: float | None = None
        self.estop = False
        self.scaling = 1.0
        self.remote_control = True
        self.polyscope = "URSoftware 5.11.1.108318 (Jun 14 2021)"
        self.tcp = [0.0] * 6
        self.payload = 0.0
        self.watchdog: float | None = None
        self.last_kick = time.monotonic()
        self.op_id = 0
        self.changes = 0
        self.register = 0  # not running
        self.pending = None
        self.motion = None
        self.stopping_until: float | None = None
        self.start_script_at: float | None = None
        self.refuse_moves = False
        self.pstop_after: float | None = None  # seconds into the next move
        self.log: list = []
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -- the controller's cycle
    def _write_register(self, running: bool, progress: int = 0):
        self.changes = (self.changes + 1) % 256
        value = (self.op_id % 128) << 24 | self.changes << 16
        if running:
            value |= 0x8000 | (progress & 0x7FFF)
        self.register = value

    def _run(self):
        while not self._stop.wait(self.cycle):
            with self.lock:
                self._tick(time.monotonic())

    def _tick(self, now: float):
        if self.start_script_at is not None and now >= self.start_script_at:
            self.start_script_at = None
            self.running = True
            self.tcp, self.payload, self.watchdog = [0.0] * 6, 0.0, None  # fresh program
            self.last_kick = now
            self.log.append(("script started",))
        if not self.running:
            return
        if self.watchdog and now - self.last_kick > 1.0 / self.watchdog:
            self.log.append(("watchdog tripped",))
            self.running, self.motion = False, None
            return
        if self.pending is not None:
            self.op_id += 1
            kind, target, speed = self.pending
            start = list(self.pose if kind == "moveL" else self.q)
            dist = float(np.max(np.abs(np.subtract(target[:3] if kind == "moveL" else target,
                                                   start[:3] if kind == "moveL" else start))))
            self.motion = dict(kind=kind, start=start, target=list(target), t=0.0,
                               duration=max(dist / speed, self.cycle), t0=now)
            self.pending = None
            self._write_register(True, 0)
        m = self.motion
        if m is None:
            return
        if self.pstop_after is not None and now - m["t0"] >= self.pstop_after:
            self.pstop_at, self.pstop_after = now, None
            self.running, self.motion = False, None  # a protective stop stops the script
            self.log.append(("protective stop",))
            return
        if self.stopping_until is not None:
            if now >= self.stopping_until:
                self.motion, self.stopping_until = None, None
                self._write_register(False)
            return
        m["t"] += self.cycle * self.scaling
        f = min(1.0, m["t"] / m["duration"])
        cur = [a + f * (b - a) for a, b in zip(m["start"], m["target"], strict=True)]
        if m["kind"] == "moveL":
            self.pose = cur
        else:
            self.q = cur
        if f >= 1.0:
            self.motion = None
            self._write_register(False)
        else:
            self._write_register(True, int(100 * f))

    def close(self):
        self._stop.set()
        self._thread.join(1.0)

    def kill_script(self):
        with self.lock:
            self.running, self.motion = False, None
            self.log.append(("script killed",))


class FakeRTDEControl:
    """``RTDEControlInterface`` facade over :class:`FakeURController`."""

    def __init__(self, c: FakeURController, *, sync_stop_blocks: bool = True):
        self.c = c
        self.sync_stop_blocks = sync_stop_blocks

    def _cmd(self, name, *args):
        self.c.log.append((name, *args))
        return self.c.running and self.c.pstop_at is None

    def setTcp(self, tcp):  # noqa: N802 - ur_rtde API
        with self.c.lock:
            ok = self._cmd("setTcp", list(tcp))
            if ok:
                self.c.tcp = list(tcp)
            return ok

    def getTCPOffset(self):  # noqa: N802
        return list(self.c.tcp)

    def setPayload(self, mass, cog):  # noqa: N802
        with self.c.lock:
            ok = self._cmd("setPayload", mass, list(cog))
            if ok:
                self.c.payload = mass
            return ok

    def setWatchdog(self, f):  # noqa: N802
        with self.c.lock:
            ok = self._cmd("setWatchdog", f)
            if ok:
                self.c.watchdog, self.c.last_kick = f, time.monotonic()
            return ok

    def kickWatchdog(self):  # noqa: N802
        self.c.last_kick = time.monotonic()
        return self.c.running

    def isProgramRunning(self):  # noqa: N802
        return self.c.running

    def reuploadScript(self):  # noqa: N802
        with self.c.lock:
            self.c.log.append(("reuploadScript",))
            if self.c.running:
                self.c.running, self.c.motion = False, None
            self.c.start_script_at = time.monotonic() + self.c.script_start_delay
            return True

    def _move(self, kind, target, speed, acc, asynchronous):
        with self.c.lock:
            self.c.log.append((kind, list(target), speed, acc, asynchronous))
            if self.c.refuse_moves or not self.c.running or self.c.pstop_at is not None:
                return False
            self.c.pending = (kind, list(target), float(speed))
            return True

    def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False):  # noqa: N802
        return self._move("moveL", pose, speed, acceleration, asynchronous)

    def moveJ(self, q, speed=1.05, acceleration=1.4, asynchronous=False):  # noqa: N802
        return self._move("moveJ", q, speed, acceleration, asynchronous)

    def getAsyncOperationProgressEx(self):  # noqa: N802
        return rtde_control.AsyncOperationStatus(self.c.register)

    def getAsyncOperationProgress(self):  # noqa: N802
        s = self.getAsyncOperationProgressEx()
        return s.progress() if s.isAsyncOperationRunning() else (s.operationId() % 2) - 2

    def _stop_motion(self, name, a, asynchronous):
        with self.c.lock:
            self.c.log.append((name, a, asynchronous))
            if self.c.motion is not None:
                self.c.stopping_until = time.monotonic() + self.c.stop_time
        if not asynchronous and self.sync_stop_blocks:
            time.sleep(self.c.stop_time)  # synchronous: returns once decelerated

    def stopL(self, a=10.0, asynchronous=False):  # noqa: N802
        self._stop_motion("stopL", a, asynchronous)

    def stopJ(self, a=2.0, asynchronous=False):  # noqa: N802
        self._stop_motion("stopJ", a, asynchronous)

    def stopScript(self):  # noqa: N802
        self.c.log.append(("stopScript",))

    def disconnect(self):
        pass


class FakeRTDEReceive:
    def __init__(self, c: FakeURController):
        self.c = c

    def getActualTCPPose(self):  # noqa: N802 - ur_rtde API
        return list(self.c.pose)

    def getActualQ(self):  # noqa: N802
        return list(self.c.q)

    def getSafetyMode(self):  # noqa: N802
        return 3 if self.c.pstop_at is not None else 1

    def getRobotMode(self):  # noqa: N802
        return 7

    def isProtectiveStopped(self):  # noqa: N802
        return self.c.pstop_at is not None

    def isEmergencyStopped(self):  # noqa: N802
        return self.c.estop

    def getSpeedScalingCombined(self):  # noqa: N802
        return self.c.scaling

    def getPayload(self):  # noqa: N802
        return self.c.payload

    def disconnect(self):
        pass


# ---------------------------------------------------------------------------- Dashboard Server
class FakeDashboardServer:
    """UR Dashboard Server on ``127.0.0.1`` (free port), one line per command."""

    def __init__(self, c: FakeURController):
        self.c = c
        self.commands: list[str] = []
        outer = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self):
                self.wfile.write(b"Connected: Universal Robots Dashboard Server\n")
                for raw in self.rfile:
                    cmd = raw.decode().strip()
                    outer.commands.append(cmd)
                    self.wfile.write((outer.reply(cmd) + "\n").encode())

        self.server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def reply(self, cmd: str) -> str:
        c = self.c
        with c.lock:
            if cmd == "PolyscopeVersion":
                return c.polyscope
            if cmd == "is in remote control":
                return "true" if c.remote_control else "false"
            if cmd == "robotmode":
                return "Robotmode: RUNNING"
            if cmd == "safetystatus":
                return "Safetystatus: " + ("PROTECTIVE_STOP" if c.pstop_at else "NORMAL")
            if cmd == "safetymode":
                return "Safetymode: " + ("PROTECTIVE_STOP" if c.pstop_at else "NORMAL")
            if cmd == "close safety popup":
                return "closing safety popup"
            if cmd == "close popup":
                return "closing popup"
            if cmd.startswith("popup "):
                return "showing popup"
            if cmd == "running":
                return f"Program running: {'true' if c.running else 'false'}"
            if cmd == "unlock protective stop":
                if c.pstop_at is not None and time.monotonic() - c.pstop_at < c.unlock_delay:
                    return ("Cannot unlock protective stop until 5s after occurrence. Always "
                            "inspect cause of protective stop before unlocking")
                c.pstop_at = None
                return "Protective stop releasing"
        return f"could not understand: '{cmd}'"

    def close(self):
        self.server.shutdown()
        self.server.server_close()


class FakeCell:
    """Controller + RTDE facades + a Dashboard Server, and a real DashboardClient for it."""

    def __init__(self, **controller_kwargs):
        self.c = FakeURController(**controller_kwargs)
        self.control = FakeRTDEControl(self.c)
        self.receive = FakeRTDEReceive(self.c)
        self.dashboard_server = FakeDashboardServer(self.c)
        self.dashboard = dashboard_client.DashboardClient("127.0.0.1",
                                                          self.dashboard_server.port)

    def arm(self, **kwargs) -> URRTDEArm:
        kw = dict(tcp_offset=[0, 0, 0.15, 0, 0, 0], payload=(1.2, [0, 0, 0.05]),
                  watchdog_frequency=5.0)
        kw.update(kwargs)
        return URRTDEArm(control=self.control, receive=self.receive, dashboard=self.dashboard,
                         **kw)

    def close(self):
        try:
            self.dashboard.disconnect()
        finally:
            self.dashboard_server.close()
            self.c.close()


@pytest.fixture
def cell(monkeypatch):
    monkeypatch.setattr(ur_arm, "UNLOCK_DELAY_S", 0.1)
    cell = FakeCell()
    yield cell
    cell.close()


@pytest.fixture
def arm(cell):
    a = cell.arm()
    yield a
    a.close()


# ---------------------------------------------------------------------------- tests
def test_settings_applied_and_move_reaches(arm, cell):
    assert cell.c.tcp == [0, 0, 0.15, 0, 0, 0] and cell.c.payload == 1.2
    assert cell.c.watchdog == 5.0
    assert np.allclose(arm.get_tcp_offset(), [0, 0, 0.15, 0, 0, 0])
    target = [0.5, 0.1, 0.2, np.pi, 0.0, 0.0]
    arm.move_linear(target, speed=1.0, acceleration=1.0, timeout=2.0)
    assert np.allclose(arm.get_tcp_pose(), target)
    kind, sent, speed, acc, asynchronous = next(e for e in cell.c.log if e[0] == "moveL")
    assert asynchronous is True and speed == 1.0


def test_move_waits_for_the_progress_register_one_cycle_late(cell):
    # a CB3 at 125 Hz: right after moveL the register still shows the previous move's end
    arm = cell.arm(poll_interval=0.001)
    try:
        arm.move_linear([0.45, 0.0, 0.2, np.pi, 0, 0], speed=1.0, acceleration=1.0, timeout=2)
        target = [0.45, 0.2, 0.2, np.pi, 0, 0]
        arm.move_linear(target, speed=1.0, acceleration=1.0, timeout=2.0)
        assert np.allclose(arm.get_tcp_pose(), target)
    finally:
        arm.close()


def test_move_returning_false_is_an_error(arm, cell):
    cell.c.refuse_moves = True
    with pytest.raises(ArmMotionError, match="returned False"):
        arm.move_linear([0.5, 0.1, 0.2, np.pi, 0, 0], speed=0.2, acceleration=0.5)


def test_a_dead_script_fails_fast(cell):
    clock = FakeClock(real_sleep=1.0)  # the controller runs on its own thread, in real time

    def sleep(seconds):
        if len(clock.sleeps) == 10:
            cell.c.kill_script()
        clock.sleep(seconds)

    arm = cell.arm(clock=clock, sleep=sleep, watchdog_frequency=None)
    try:
        with pytest.raises(ArmMotionError, match="control script stopped during moveL"):
            arm.move_linear([0.45, 0.0, 0.1, np.pi, 0, 0], speed=0.05, acceleration=0.5,
                            timeout=10.0)
        assert len(clock.sleeps) <= 12  # the poll after the kill, not the 10 s timeout
    finally:
        arm.close()


def test_timeout_is_motion_time_at_the_pendants_speed_scaling(arm, cell):
    cell.c.scaling = 0.25  # slider at 25 %: a 0.2 s move takes 0.8 s
    target = [0.45, 0.0, 0.1, np.pi, 0, 0]
    arm.move_linear(target, speed=1.0, acceleration=1.0, timeout=0.5)
    assert np.allclose(arm.get_tcp_pose(), target)


def test_timeout_stops_the_arm(arm, cell):
    with pytest.raises(ArmMotionError, match="did not finish"):
        arm.move_joint([0.0] * 6, speed=0.1, acceleration=0.5, timeout=0.1)
    assert any(e[0] == "stopJ" and e[2] is True for e in cell.c.log)


def test_stopping_never_starves_the_watchdog_kicker(cell):
    # the kicker needs the driver's lock: no wait may hold it, and no stop may block under it
    cell.c.stop_time = 0.6  # a synchronous stopL would block this long
    clock = FakeClock(real_sleep=1.0)
    waits_holding_the_lock = []
    real_stop = cell.control._stop_motion

    def sleep(seconds):
        waits_holding_the_lock.append(arm._lock._is_owned())
        clock.sleep(seconds)

    def stop_motion(name, a, asynchronous):
        waits_holding_the_lock.append(arm._lock._is_owned() and not asynchronous)
        real_stop(name, a, asynchronous)

    cell.control._stop_motion = stop_motion
    arm = cell.arm(clock=clock, sleep=sleep, watchdog_thread=False)
    try:
        with pytest.raises(ArmMotionError, match="did not finish"):
            arm.move_linear([0.45, 0.0, 0.0, np.pi, 0, 0], speed=0.05, acceleration=0.5,
                            timeout=0.05)
        arm.stop()
        assert any(e[0] == "stopL" for e in cell.c.log)
        assert waits_holding_the_lock and not any(waits_holding_the_lock)
    finally:
        arm.close()


def test_protective_stop_recovery_reuploads_and_sets_tcp_payload_watchdog_again(arm, cell):
    cell.c.pstop_after = 0.05
    with pytest.raises(ProtectiveStopError):
        arm.move_linear([0.45, 0.0, 0.1, np.pi, 0, 0], speed=0.1, acceleration=0.5)
    assert arm.get_status().protective_stopped and not arm.get_status().ok
    clock = FakeClock(real_sleep=1.0)
    arm._clock, arm._sleep = clock, clock.sleep  # from the stop on, the driver's time is fake
    arm._pstop_seen_at = clock()
    assert arm.recover_from_protective_stop(timeout=5.0) is True
    assert clock.sleeps[0] == pytest.approx(ur_arm.UNLOCK_DELAY_S)  # the controller's delay
    sent = cell.dashboard_server.commands
    assert sent.index("close safety popup") < sent.index("unlock protective stop")
    names = [e[0] for e in cell.c.log]
    i_up = names.index("reuploadScript")
    i_start = names.index("script started")
    assert i_up < i_start < max(i for i, n in enumerate(names) if n == "setTcp")
    assert cell.c.tcp == [0, 0, 0.15, 0, 0, 0] and cell.c.payload == 1.2
    assert cell.c.watchdog == 5.0 and arm.get_status().ok
    arm.move_linear([0.45, 0.0, 0.25, np.pi, 0, 0], speed=1.0, acceleration=0.5, timeout=2.0)


def test_recovery_reports_failure_when_the_script_does_not_start(arm, cell):
    cell.c.script_start_delay = 60.0
    cell.c.pstop_after = 0.02
    with pytest.raises(ProtectiveStopError):
        arm.move_linear([0.45, 0.0, 0.1, np.pi, 0, 0], speed=0.1, acceleration=0.5)
    assert arm.recover_from_protective_stop(timeout=1.0) is False


def test_unlock_refused_until_the_delay_then_succeeds(cell, monkeypatch):
    monkeypatch.setattr(ur_arm, "UNLOCK_DELAY_S", 0.0)  # the driver does not wait ...
    cell.c.unlock_delay = 0.3  # ... but the controller refuses for 0.3 s
    arm = cell.arm()
    try:
        cell.c.pstop_after = 0.02
        with pytest.raises(ProtectiveStopError):
            arm.move_linear([0.45, 0.0, 0.1, np.pi, 0, 0], speed=0.1, acceleration=0.5)
        assert arm.recover_from_protective_stop(timeout=5.0) is True
        assert cell.dashboard_server.commands.count("unlock protective stop") >= 2
    finally:
        arm.close()


def test_script_stopped_before_a_move_is_reuploaded_with_settings(arm, cell):
    cell.c.kill_script()
    target = [0.45, 0.05, 0.25, np.pi, 0, 0]
    arm.move_linear(target, speed=1.0, acceleration=1.0, timeout=2.0)
    assert np.allclose(arm.get_tcp_pose(), target)
    assert cell.c.tcp == [0, 0, 0.15, 0, 0, 0] and cell.c.watchdog == 5.0


def test_watchdog_alive_means_a_kick_within_two_periods(cell):
    clock = FakeClock()
    arm = cell.arm(clock=clock, sleep=clock.sleep, watchdog_frequency=5.0,
                   watchdog_thread=False)
    try:
        assert cell.c.watchdog == 5.0 and not arm.watchdog_alive  # set, never kicked
        arm.kick_watchdog()
        assert arm.kicks == 1 and arm.watchdog_alive
        clock.advance(0.4)  # two periods of 5 Hz
        assert arm.watchdog_alive
        clock.advance(0.001)
        assert not arm.watchdog_alive
        arm.kick_watchdog()
        assert arm.kicks == 2 and arm.watchdog_alive
    finally:
        arm.close()


def test_the_kicker_thread_kicks_the_watchdog(arm, cell):
    kicked_at = cell.c.last_kick
    deadline = time.monotonic() + 10.0  # a bound for a stalled thread, not a timing window
    while arm.kicks < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert arm.kicks >= 3 and arm._kicker.is_alive()
    assert cell.c.last_kick > kicked_at  # the kicks reach the controller


def test_constructor_errors_are_wrapped_with_the_fix():
    with socket.socket() as probe:  # the real ur_rtde against a port nothing listens on
        if probe.connect_ex(("127.0.0.1", 30004)) == 0:
            pytest.fail("something listens on 127.0.0.1:30004; this test needs it closed")
    with pytest.raises(HardwareError, match=r"RTDEReceiveInterface\('127.0.0.1'\) failed: .*"
                                            r"30004.*Remote Control mode"):
        URRTDEArm("127.0.0.1")


class _SilentServer:
    """Accepts connections and never says a word (no Dashboard Server greeting)."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self.conns = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        try:
            while True:
                self.conns.append(self.sock.accept()[0])
        except OSError:
            pass

    def close(self):
        for c in self.conns:
            c.close()
        self.sock.close()


def test_a_dashboard_that_never_greets_is_a_hardware_error_within_seconds(cell):
    silent = _SilentServer()
    arm = URRTDEArm(control=cell.control, receive=cell.receive, watchdog_frequency=5.0,
                    dashboard=dashboard_client.DashboardClient("127.0.0.1", silent.port))
    try:
        cell.c.pstop_after = 0.02
        with pytest.raises(ProtectiveStopError):
            arm.move_linear([0.45, 0.0, 0.1, np.pi, 0, 0], speed=0.1, acceleration=0.5)
        t0 = time.monotonic()
        with pytest.raises(HardwareError, match="Dashboard Server.*Fix"):
            arm.recover_from_protective_stop(timeout=5.0)
        assert time.monotonic() - t0 < 10.0
    finally:
        arm.close()
        silent.close()


def test_a_runtime_error_from_ur_rtde_during_a_move_is_a_hardware_error(arm, cell, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("RTDE control script is not running!")

    monkeypatch.setattr(cell.control, "moveL", boom)
    with pytest.raises(HardwareError, match="sending moveL.*not running.*Fix"):
        arm.move_linear([0.45, 0.0, 0.25, np.pi, 0, 0], speed=0.1, acceleration=0.5)

"""URRTDEArm against fakes with ur_rtde's semantics (False on failure, async moves, dashboard)."""

from __future__ import annotations

import time

import numpy as np
import pytest

import csar_torchrl.envs.real.ur_arm as ur_arm
from csar_torchrl.envs.real.interfaces import ArmMotionError, ProtectiveStopError
from csar_torchrl.envs.real.ur_arm import URRTDEArm


class FakeRobot:
    """Shared state of the three ur_rtde interfaces."""

    def __init__(self):
        self.pose = [0.45, 0.0, 0.3, np.pi, 0.0, 0.0]
        self.q = [np.pi, -1.5, 1.5, -1.5, -1.5, 0.0]
        self.pstop_at = None
        self.running = True
        self.target = None
        self.polls_left = 0
        self.refuse = False
        self.stop_after_polls = None
        self.hang = False
        self.log = []


class FakeControl:
    def __init__(self, r: FakeRobot):
        self.r = r
        self.kicks = 0

    def setWatchdog(self, f):  # noqa: N802 - ur_rtde API
        self.r.log.append(("setWatchdog", f))
        return True

    def kickWatchdog(self):  # noqa: N802
        self.kicks += 1
        return True

    def isProgramRunning(self):  # noqa: N802
        return self.r.running

    def reuploadScript(self):  # noqa: N802
        self.r.log.append(("reuploadScript",))
        self.r.running = True
        return True

    def _move(self, kind, target, speed, acc, asynchronous):
        self.r.log.append((kind, list(target), speed, acc, asynchronous))
        if self.r.refuse or self.r.pstop_at is not None:
            return False
        self.r.target = (kind, list(target))
        self.r.polls_left = 3
        return True

    def moveL(self, pose, speed, acc, asynchronous):  # noqa: N802
        return self._move("moveL", pose, speed, acc, asynchronous)

    def moveJ(self, q, speed, acc, asynchronous):  # noqa: N802
        return self._move("moveJ", q, speed, acc, asynchronous)

    def getAsyncOperationProgress(self):  # noqa: N802
        r = self.r
        if r.target is None:
            return -1
        if r.stop_after_polls is not None:
            r.stop_after_polls -= 1
            if r.stop_after_polls <= 0:
                r.pstop_at, r.target, r.stop_after_polls = time.monotonic(), None, None
                return -1
        if r.hang:
            return 0
        r.polls_left -= 1
        if r.polls_left <= 0:
            kind, tgt = r.target
            if kind == "moveL":
                r.pose = tgt
            else:
                r.q = tgt
            r.target = None
            return -1
        return 1

    def stopL(self, a):  # noqa: N802
        self.r.log.append(("stopL", a))
        self.r.target = None

    def stopJ(self, a):  # noqa: N802
        self.r.log.append(("stopJ", a))
        self.r.target = None


class FakeReceive:
    def __init__(self, r: FakeRobot):
        self.r = r

    def getActualTCPPose(self):  # noqa: N802
        return list(self.r.pose)

    def getActualQ(self):  # noqa: N802
        return list(self.r.q)

    def getSafetyMode(self):  # noqa: N802
        return 3 if self.r.pstop_at is not None else 1

    def getRobotMode(self):  # noqa: N802
        return 7

    def isProtectiveStopped(self):  # noqa: N802
        return self.r.pstop_at is not None

    def isEmergencyStopped(self):  # noqa: N802
        return False


class FakeDashboard:
    def __init__(self, r: FakeRobot, delay: float):
        self.r, self.delay = r, delay
        self.connected = False

    def isConnected(self):  # noqa: N802
        return self.connected

    def connect(self):
        self.connected = True

    def closeSafetyPopup(self):  # noqa: N802
        self.r.log.append(("closeSafetyPopup",))

    def unlockProtectiveStop(self):  # noqa: N802
        # the controller refuses the unlock until `delay` s after the stop (5 s on a real UR)
        if time.monotonic() - self.r.pstop_at < self.delay:
            raise RuntimeError("Cannot unlock protective stop until 5s after occurrence")
        self.r.log.append(("unlockProtectiveStop",))
        self.r.pstop_at = None
        self.r.running = False  # the control script stops with a protective stop


@pytest.fixture
def arm(monkeypatch):
    monkeypatch.setattr(ur_arm, "UNLOCK_DELAY_S", 0.1)
    r = FakeRobot()
    a = URRTDEArm(control=FakeControl(r), receive=FakeReceive(r), dashboard=FakeDashboard(r, 0.1),
                  watchdog_frequency=50.0, poll_interval=0.001)
    a.fake = r
    yield a
    a.close()


def test_move_checks_result_and_reaches(arm):
    target = [0.5, 0.1, 0.2, np.pi, 0.0, 0.0]
    arm.move_linear(target, speed=0.2, acceleration=0.5, timeout=2.0)
    assert np.allclose(arm.get_tcp_pose(), target)
    kind, sent, speed, acc, asynchronous = arm.fake.log[-1]
    assert kind == "moveL" and asynchronous is True and speed == 0.2
    arm.fake.refuse = True
    with pytest.raises(ArmMotionError, match="returned False"):
        arm.move_linear(target, speed=0.2, acceleration=0.5)


def test_timeout_stops_the_arm(arm):
    arm.fake.hang = True
    with pytest.raises(ArmMotionError, match="did not finish"):
        arm.move_joint([0.0] * 6, speed=0.5, acceleration=0.5, timeout=0.05)
    assert ("stopJ", 2.0) in arm.fake.log


def test_protective_stop_then_recovery_after_the_unlock_delay(arm):
    arm.fake.stop_after_polls = 1
    with pytest.raises(ProtectiveStopError):
        arm.move_linear([0.5, 0.0, 0.1, np.pi, 0, 0], speed=0.2, acceleration=0.5)
    assert arm.get_status().protective_stopped and not arm.get_status().ok
    t0 = time.monotonic()
    assert arm.recover_from_protective_stop(timeout=5.0)
    assert time.monotonic() - t0 >= 0.05  # waited for the controller's unlock delay
    names = [e[0] for e in arm.fake.log]
    assert names.index("closeSafetyPopup") < names.index("unlockProtectiveStop")
    assert "reuploadScript" in names and arm.get_status().ok
    arm.move_linear([0.45, 0.0, 0.25, np.pi, 0, 0], speed=0.2, acceleration=0.5)


def test_watchdog_is_set_and_kicked(arm):
    assert ("setWatchdog", 50.0) in arm.fake.log
    time.sleep(0.1)
    assert arm.control.kicks >= 2

"""Robotiq EPick vacuum gripper drivers: the URCap socket (here) and Modbus RTU
(:class:`~csar_torchrl.envs.real.drivers.epick_modbus.EPickModbusGripper`), over one shared
:class:`EPickLogic`.

A plain vacuum valve on a UR digital output is
:class:`~csar_torchrl.envs.real.drivers.valve_gripper.ToolDigitalOutputGripper`.

EPick variables, by the names the Robotiq URCap socket uses (the Robotiq gripper URCap's
URScript alias table; SDU ur_rtde's ``RobotiqGripper``; PickNik's ``ros2_epick_gripper`` for
the Modbus byte of each):

=====  ======================================================================================
ACT    activation request (1 = activate; 0 = reset, clears faults)
MOD    mode: 0 automatic, 1 advanced (the requested pressures are used as given)
GTO    "go to": 1 = regulate towards the requested pressure
ATR    automatic release (0 normal)
POS    SET: requested (maximum) vacuum, 0-255 kPa absolute: ``POS < 100`` grip (0 = -100 kPa,
       maximum vacuum), ``POS = 100`` passive release, ``POS > 100`` active release (blow-off).
       GET: the **actual** pressure, same scale.
SPE    grip timeout / release time in units of 100 ms (0-255)
FOR    minimum vacuum for object detection (same scale as POS, advanced mode)
STA    status: 0 not activated, 1 activating, 3 operational
OBJ    object detection: 0 regulating (unknown), 1 object held at the minimum vacuum,
       2 object held at the requested vacuum, 3 no object (timeout reached or object lost)
FLT    fault code (0 = none)
PRE    echo of the requested pressure (the request has been taken once PRE equals POS)
=====  ======================================================================================

The URCap exposes them on TCP port 63352 as ASCII: ``SET VAR v [VAR v ...]`` is answered
``ack``; ``GET VAR`` is answered ``VAR value``; a value the gripper cannot give right now is
answered ``VAR ?``. :class:`EPickSocketGripper` speaks that protocol and
the tests' ``EPickLoopbackServer`` (``tests/envs/real/drivers/epick_server.py``) serves it. Over
Modbus RTU (:class:`~csar_torchrl.envs.real.drivers.epick_modbus.EPickModbusGripper`)
``POS``/``SPE``/``FOR`` are command bytes 3-5 and ``PRE``/``POS`` status bytes 3-4.
"""

from __future__ import annotations

import abc
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Callable

from csar_torchrl.envs.real.interfaces import GripperDriver, GripperError

logger = logging.getLogger(__name__)

URCAP_PORT = 63352

#: object-detection values meaning "an object is held"
_HELD = (1, 2)
#: the pressure scale's atmosphere (0 = -100 kPa, 100 = 0 kPa relative, 255 = +155 kPa)
ATMOSPHERE = 100
#: the longest reply the URCap sends (``VAR value``); more without an end is not the URCap
MAX_REPLY_BYTES = 64
#: the most unrequested bytes taken before a command (the tail of one late reply is a few
#: bytes); more means the peer sends on its own, and the connection is closed
MAX_STALE_BYTES = 4 * MAX_REPLY_BYTES
#: the longest reply deadline and quiet gap accepted (seconds)
MAX_TIMEOUT = 60.0
#: a ``GET`` value: an unsigned decimal of at most three digits (EPick registers are bytes)
_VALUE = re.compile(r"[0-9]{1,3}")


def _seconds(name: str, value: float) -> float:
    """``value`` as a finite, positive number of seconds <= :data:`MAX_TIMEOUT`."""
    try:
        seconds = float(value)
    except (TypeError, ValueError):
        seconds = math.nan
    if not 0.0 < seconds <= MAX_TIMEOUT:
        raise ValueError(
            f"EPickSocketGripper {name} must be a number of seconds in (0, {MAX_TIMEOUT:g}], "
            f"got {value!r}."
        )
    return seconds


class EPickLogic(GripperDriver):
    """Activate/grip/release logic shared by the socket and Modbus transports.

    A transport implements ``set_vars(**values)`` and ``get_var(name)`` over the URCap's
    variable names (the module docstring's table).

    Keyword Args:
        grip_pressure, min_vacuum, release_pressure: POS/FOR values (see the module docstring).
        poll_interval: seconds between status polls.
        clock: the monotonic clock the activate/grip/release deadlines are measured on.
        sleep: waits between polls (seconds); a test passes a fake clock's ``sleep``.
    """

    def __init__(
        self,
        *,
        grip_pressure: int = 0,
        min_vacuum: int = 75,
        release_pressure: int = 255,
        poll_interval: float = 0.01,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        for name, v in (("grip_pressure", grip_pressure), ("min_vacuum", min_vacuum)):
            if not 0 <= int(v) < 100:
                raise ValueError(
                    f"EPick {name} must be in [0, 99] (POS/FOR < 100 means vacuum), got {v}."
                )
        if not 100 <= int(release_pressure) <= 255:
            raise ValueError(
                f"EPick release_pressure must be in [100, 255], got {release_pressure}."
            )
        self.grip_pressure = int(grip_pressure)
        self.min_vacuum = int(min_vacuum)
        self.release_pressure = int(release_pressure)
        self.poll_interval = float(poll_interval)
        self._clock, self._sleep = clock, sleep

    # the transports (URCap socket, Modbus RTU) implement these two
    @abc.abstractmethod
    def set_vars(self, **values: int) -> None:
        """Writes EPick variables (``ACT``, ``GTO``, ``MOD``, ``POS``, ``SPE``, ``FOR``)."""

    @abc.abstractmethod
    def get_var(self, name: str) -> int:
        """Reads one EPick variable (``STA``, ``OBJ``, ``FLT``, ``PRE``, ``POS``, ...)."""

    def _check_fault(self) -> None:
        flt = self.get_var("FLT")
        if flt != 0:
            raise GripperError(
                f"EPick reports fault FLT={flt} (see the EPick manual's fault table); "
                "fix the cause (air supply, obstruction) and call activate() to clear it."
            )

    def activate(self, *, timeout: float = 5.0) -> None:
        """Reset, then activate with an atmospheric request (``POS = FOR = 100``, as PickNik's
        driver does, so that ``PRE`` reads 100 until the first grip); wait for ``STA == 3``."""
        self.set_vars(ACT=0)
        self.set_vars(ACT=1, MOD=1, GTO=1, POS=ATMOSPHERE, SPE=10, FOR=ATMOSPHERE)
        deadline = self._clock() + timeout
        while self._clock() < deadline:
            if self.get_var("STA") == 3:
                return
            self._sleep(self.poll_interval)
        raise GripperError(
            f"EPick did not become operational (STA == 3) within {timeout} s; check the "
            "gripper's power/air supply and that the URCap is installed and running."
        )

    def _wait_echo(self, pressure: int, deadline: float, what: str) -> None:
        while self.get_var("PRE") != pressure:
            if self._clock() > deadline:
                self._check_fault()
                raise GripperError(
                    f"EPick did not take the {what} request (PRE never echoed POS={pressure}); "
                    "check that it is activated (activate()) and powered."
                )
            self._sleep(self.poll_interval)

    def _request(self, pressure: int, deadline: float, what: str, **values: int) -> None:
        """Send a request and wait until ``PRE`` echoes it: until the gripper has taken a
        request, ``OBJ`` still describes the previous one (ur_rtde's ``RobotiqGripper`` waits on
        ``PRE`` the same way). If ``PRE`` already shows this grip pressure the echo would prove
        nothing, so an atmospheric request goes first."""
        if pressure < ATMOSPHERE and self.get_var("PRE") == pressure:
            self.set_vars(MOD=1, POS=ATMOSPHERE, GTO=1)
            self._wait_echo(ATMOSPHERE, deadline, what)
        self.set_vars(MOD=1, POS=pressure, **values, GTO=1)
        self._wait_echo(pressure, deadline, what)

    def grip(self, *, timeout: float = 2.0) -> bool:
        """Regulate to ``grip_pressure`` with the gripper's own timeout ``SPE``; True if held."""
        spe = max(1, min(255, int(round(timeout * 10))))
        deadline = self._clock() + timeout + 0.5
        self._request(self.grip_pressure, deadline, "grip", SPE=spe, FOR=self.min_vacuum)
        while self._clock() < deadline:
            obj = self.get_var("OBJ")
            if obj in _HELD:
                return True
            if obj == 3:
                return False
            self._sleep(self.poll_interval)
        self._check_fault()
        logger.warning("EPick still regulating (OBJ == 0) %.1f s after grip(); no object", timeout)
        return False

    def release(self, *, timeout: float = 2.0) -> None:
        """Release (``POS >= 100``) and wait until no object is reported."""
        spe = max(1, min(255, int(round(min(timeout, 25.5) * 10))))
        deadline = self._clock() + timeout
        self._request(self.release_pressure, deadline, "release", SPE=spe)
        while self._clock() < deadline:
            if self.get_var("OBJ") not in _HELD:
                return
            self._sleep(self.poll_interval)
        raise GripperError(f"EPick still reports an object {timeout} s after release().")

    def object_detected(self) -> bool:
        """True while ``OBJ`` is 1 or 2."""
        return self.get_var("OBJ") in _HELD

    def status(self) -> dict:
        """The variables both transports can read (``POS`` = actual pressure)."""
        return {k: self.get_var(k) for k in ("ACT", "MOD", "GTO", "STA", "OBJ", "FLT", "PRE",
                                              "POS")}


class EPickSocketGripper(EPickLogic):
    """Robotiq EPick through the Robotiq URCap's ASCII socket (``SET``/``GET``, port 63352).

    Replies are read against a deadline of ``timeout`` seconds each, whatever arrives: a reply
    is complete at ``ack`` (``SET``) or at its newline (``GET``), or, from a peer that ends
    ``GET`` replies without newline, once a whole ``VAR value`` has been followed by
    ``quiet_gap`` seconds of silence. More than :data:`MAX_REPLY_BYTES` without a complete reply
    closes the connection with a :class:`GripperError`; bytes left over from an earlier reply
    are discarded before the next command, so a slow or dribbled reply never shifts the
    replies of later commands.

    Args:
        host: the robot controller's IP address (the URCap runs on the controller).

    Keyword Args:
        port: the URCap socket port (63352).
        timeout: the deadline for one reply, seconds.
        quiet_gap: silence that ends a newline-less ``GET`` reply, seconds.
        retries_on_unreadable: how many times a ``VAR ?`` reply is retried before raising.
        grip_pressure, min_vacuum, release_pressure, poll_interval, clock, sleep: as
            :class:`EPickLogic` (one reply's deadline runs on the socket's own, real clock).

    Examples:
        >>> from tests.envs.real.drivers.epick_server import EPickLoopbackServer
        >>> with EPickLoopbackServer(object_present=True) as server:
        ...     with EPickSocketGripper("127.0.0.1", port=server.port) as gripper:
        ...         gripper.activate()
        ...         gripper.grip()
        True
    """

    def __init__(
        self,
        host: str,
        *,
        port: int = URCAP_PORT,
        timeout: float = 2.0,
        quiet_gap: float = 0.1,
        retries_on_unreadable: int = 3,
        connect: bool = True,
        **logic_kwargs,
    ):
        super().__init__(**logic_kwargs)
        self.host, self.port = host, int(port)
        self.timeout = _seconds("timeout", timeout)
        self.quiet_gap = _seconds("quiet_gap", quiet_gap)
        if not self.quiet_gap < self.timeout:
            raise ValueError(
                f"EPickSocketGripper quiet_gap ({self.quiet_gap} s) must be shorter than "
                f"timeout ({self.timeout} s): a reply has to fit in the deadline."
            )
        self.retries_on_unreadable = int(retries_on_unreadable)
        self._sock: socket.socket | None = None
        self._buf = b""
        self._get_newlines: bool | None = None  # learnt from the peer's first GET reply
        self._lock = threading.Lock()
        if connect:
            self.connect()

    def connect(self) -> None:
        """Open the socket."""
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        except OSError as err:
            raise GripperError(
                f"cannot connect to the EPick URCap socket at {self.host}:{self.port} ({err}); "
                "check the robot IP, that the Robotiq Vacuum Grippers URCap is installed and "
                "the gripper is enabled on the teach pendant."
            ) from err
        self._buf = b""
        self._get_newlines = None

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _dropped(self, why: str) -> GripperError:
        self.close()
        return GripperError(
            f"the connection to the EPick URCap socket at {self.host}:{self.port} dropped "
            f"({why}); the gripper state is unknown. Check the cable/network and the URCap, "
            "then create a new EPickSocketGripper (or call connect()) and activate() again."
        )

    def _discard_stale(self) -> None:
        """Drop what is left of earlier replies (a late newline, the tail of a slow reply).

        At most :data:`MAX_STALE_BYTES` are taken: a peer that sends more on its own (a flood)
        is not the URCap, and the connection is closed with a :class:`GripperError`."""
        assert self._sock is not None
        self._sock.setblocking(False)
        try:
            while True:
                chunk = self._sock.recv(MAX_STALE_BYTES + 1 - len(self._buf))
                if not chunk:
                    raise self._dropped("closed by the peer")
                self._buf += chunk
                if len(self._buf) > MAX_STALE_BYTES:
                    raise self._dropped(
                        f"more than {MAX_STALE_BYTES} unrequested bytes before a command "
                        f"({self._buf[:24]!r}...); this is not the Robotiq URCap, or another "
                        "client shares the socket"
                    )
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as err:
            raise self._dropped(str(err)) from err
        finally:
            if self._sock is not None:
                self._sock.settimeout(self.timeout)  # blocking again, with the deadline
        if self._buf.strip():
            logger.warning("EPick: discarding %r left over from an earlier reply", self._buf)
        self._buf = b""

    def _complete(self, buf: bytes, expect: str, name: str | None) -> tuple[int, bool] | None:
        """``(length, needs_quiet)`` of a complete reply at the start of ``buf``, else None."""
        if expect == "set":
            if buf.startswith(b"ack"):
                return 3, False
            if b"ack".startswith(buf):
                return None  # a dribbled "a", "ac"
        nl = buf.find(b"\n")
        if nl >= 0:
            return nl + 1, False
        if buf == b"?":
            return 1, False
        if expect == "get" and self._get_newlines is not True:
            if re.fullmatch(rb"[A-Z]{3} (\d+|\?)\r?", buf) and buf.startswith(name.encode()):
                return len(buf), True
        return None

    def _read_reply(self, expect: str, name: str | None = None) -> str:
        assert self._sock is not None
        # the socket's timeouts are real seconds: this deadline is not on the injected clock
        deadline = time.monotonic() + self.timeout
        buf = b""
        while True:
            buf = buf.lstrip(b"\r\n ")
            done = self._complete(buf, expect, name)
            if done is not None and not done[1]:
                n = done[0]
                if expect == "get":
                    self._get_newlines = buf[:n].endswith(b"\n")
                self._buf = buf[n:]
                return buf[:n].decode("ascii", errors="replace").strip()
            if len(buf) > MAX_REPLY_BYTES:
                raise self._dropped(
                    f"{len(buf)} bytes without a complete reply ({buf[:24]!r}...); this is not "
                    "the Robotiq URCap, or the line is corrupted"
                )
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                got = f"; got only {buf!r}" if buf else ""
                raise self._dropped(f"no complete reply within {self.timeout} s{got}")
            wait = min(remaining, self.quiet_gap) if done is not None else remaining
            self._sock.settimeout(wait)
            try:
                chunk = self._sock.recv(1024)
            except TimeoutError:
                if done is not None:  # a whole "VAR value", then silence: the peer's reply end
                    self._get_newlines = False
                    self._buf = buf[done[0]:]
                    return buf[: done[0]].decode("ascii", errors="replace").strip()
                continue
            except OSError as err:
                raise self._dropped(str(err)) from err
            if not chunk:
                raise self._dropped("closed by the peer")
            buf += chunk

    def _transact(self, command: str, expect: str, name: str | None = None) -> str:
        with self._lock:
            if self._sock is None:
                raise self._dropped("not connected")
            self._discard_stale()
            try:
                self._sock.sendall((command + "\n").encode("ascii"))
            except OSError as err:
                raise self._dropped(str(err)) from err
            return self._read_reply(expect, name)

    def set_vars(self, **values: int) -> None:
        """``SET A 1 B 2`` -> expect ``ack``."""
        cmd = "SET " + " ".join(f"{k} {int(v)}" for k, v in values.items())
        reply = self._transact(cmd, "set")
        if reply != "ack":
            raise GripperError(
                f"EPick URCap answered {reply!r} to {cmd!r} instead of 'ack' (a '?' means a "
                "variable name or value it does not accept)."
            )

    def get_var(self, name: str) -> int:
        """``GET VAR`` -> ``VAR value``; retries ``VAR ?`` replies, then raises."""
        for _ in range(self.retries_on_unreadable + 1):
            reply = self._transact(f"GET {name}", "get", name)
            parts = reply.split()
            if parts == ["?"]:
                raise GripperError(
                    f"EPick URCap answered '?' to 'GET {name}': it does not know {name!r}."
                )
            if len(parts) != 2 or parts[0] != name:
                raise GripperError(f"EPick answered {reply!r} to 'GET {name}'.")
            if parts[1] == "?":
                self._sleep(self.poll_interval)
                continue
            if not _VALUE.fullmatch(parts[1]) or int(parts[1]) > 255:
                raise GripperError(
                    f"EPick answered {reply!r} to 'GET {name}': not a register value (an "
                    "unsigned byte, 0-255); this is not the Robotiq URCap, or the line is "
                    "corrupted."
                )
            return int(parts[1])
        raise GripperError(
            f"EPick answered '{name} ?' (unreadable) to 'GET {name}' "
            f"{self.retries_on_unreadable + 1} times; the gripper may be in an emergency stop, "
            "not activated or not connected to the tool flange."
        )

"""Robotiq EPick vacuum gripper drivers: the URCap socket, Modbus RTU, and a tool-output valve.

EPick registers (Robotiq EPick instruction manual, section "Control"):

=====  ======================================================================================
ACT    activation request / status echo (1 = activate; 0 = reset, clears faults)
MOD    mode: 0 automatic, 1 advanced (PR/SP/FR used as given)
GTO    "go to": 1 = regulate towards the requested pressure PR
PR     pressure request, 0-255 in kPa relative to 100: ``PR < 100`` grip (vacuum, 0 = maximum
       vacuum -100 kPa), ``PR = 100`` passive release, ``PR > 100`` active release (blow-off)
SP     grip timeout / release time in units of 100 ms (0-255)
FR     minimum vacuum for object detection (same scale as PR, advanced mode)
STA    status: 0 not activated, 1 activating, 3 operational
OBJ    object detection: 0 regulating (unknown), 1 object held at the minimum vacuum,
       2 object held at the requested vacuum, 3 no object (timeout reached or object lost)
VAS    vacuum actuator status: 0 standby, 1 gripping, 2 passive releasing, 3 active releasing
FLT    fault code (0 = none)
PO     actual pressure (same scale as PR)
=====  ======================================================================================

The URCap exposes them on TCP port 63352 as ASCII lines: ``SET VAR v [VAR v ...]`` is answered
``ack``; ``GET VAR`` is answered ``VAR value``; a variable the gripper cannot read right now is
answered ``?``. :class:`EPickSocketGripper` speaks that protocol;
:class:`~csar_torchrl.envs.real.epick_server.EPickLoopbackServer` serves it for tests.
"""

from __future__ import annotations

import abc
import logging
import socket
import threading
import time

from csar_torchrl.envs.real._optional import require
from csar_torchrl.envs.real.interfaces import GripperDriver, GripperError

logger = logging.getLogger(__name__)

URCAP_PORT = 63352

#: object-detection values meaning "an object is held"
_HELD = (1, 2)


class _EPickLogic(GripperDriver):
    """Activate/grip/release logic shared by the socket and Modbus transports."""

    def __init__(
        self,
        *,
        grip_pressure: int = 0,
        min_vacuum: int = 75,
        release_pressure: int = 255,
        poll_interval: float = 0.01,
    ):
        for name, v in (("grip_pressure", grip_pressure), ("min_vacuum", min_vacuum)):
            if not 0 <= int(v) < 100:
                raise ValueError(
                    f"EPick {name} must be in [0, 99] (PR < 100 means vacuum), got {v}."
                )
        if not 100 <= int(release_pressure) <= 255:
            raise ValueError(
                f"EPick release_pressure must be in [100, 255], got {release_pressure}."
            )
        self.grip_pressure = int(grip_pressure)
        self.min_vacuum = int(min_vacuum)
        self.release_pressure = int(release_pressure)
        self.poll_interval = float(poll_interval)

    # the transports (URCap socket, Modbus RTU) implement these two
    @abc.abstractmethod
    def set_vars(self, **values: int) -> None:
        """Writes EPick registers (``ACT``, ``GTO``, ``MOD``, ``PR``, ...) in one command."""

    @abc.abstractmethod
    def get_var(self, name: str) -> int:
        """Reads one EPick register (``STA``, ``OBJ``, ``FLT``, ...)."""

    def _check_fault(self) -> None:
        flt = self.get_var("FLT")
        if flt != 0:
            raise GripperError(
                f"EPick reports fault FLT={flt} (see the EPick manual's fault table); "
                "fix the cause (air supply, obstruction) and call activate() to clear it."
            )

    def activate(self, *, timeout: float = 5.0) -> None:
        """Reset then activate; wait until ``STA == 3`` (operational)."""
        self.set_vars(ACT=0)
        self.set_vars(ACT=1, MOD=1, GTO=0)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.get_var("STA") == 3:
                return
            time.sleep(self.poll_interval)
        raise GripperError(
            f"EPick did not become operational (STA == 3) within {timeout} s; check the "
            "gripper's power/air supply and that the URCap is installed and running."
        )

    def grip(self, *, timeout: float = 2.0) -> bool:
        """Regulate to ``grip_pressure`` with the gripper's own timeout ``SP``; True if held."""
        sp = max(1, min(255, int(round(timeout * 10))))
        self.set_vars(MOD=1, PR=self.grip_pressure, SP=sp, FR=self.min_vacuum, GTO=1)
        deadline = time.monotonic() + timeout + 0.5
        while time.monotonic() < deadline:
            obj = self.get_var("OBJ")
            if obj in _HELD:
                return True
            if obj == 3:
                return False
            time.sleep(self.poll_interval)
        self._check_fault()
        logger.warning("EPick still regulating (OBJ == 0) %.1f s after grip(); no object", timeout)
        return False

    def release(self, *, timeout: float = 2.0) -> None:
        """Release (``PR >= 100``) and wait until no object is reported."""
        sp = max(1, min(255, int(round(min(timeout, 25.5) * 10))))
        self.set_vars(MOD=1, PR=self.release_pressure, SP=sp, GTO=1)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.get_var("OBJ") not in _HELD:
                return
            time.sleep(self.poll_interval)
        raise GripperError(f"EPick still reports an object {timeout} s after release().")

    def object_detected(self) -> bool:
        """True while ``OBJ`` is 1 or 2."""
        return self.get_var("OBJ") in _HELD

    def status(self) -> dict:
        """All readable registers."""
        return {k: self.get_var(k) for k in ("ACT", "MOD", "GTO", "STA", "OBJ", "VAS", "FLT",
                                              "PR", "PO")}


class EPickSocketGripper(_EPickLogic):
    """Robotiq EPick through the Robotiq URCap's ASCII socket (``SET``/``GET``, port 63352).

    Args:
        host: the robot controller's IP address (the URCap runs on the controller).

    Keyword Args:
        port: the URCap socket port (63352).
        timeout: socket timeout per reply, seconds.
        retries_on_unreadable: how many times a ``?`` reply is retried before raising.
        grip_pressure, min_vacuum, release_pressure: PR/FR values (see the module docstring).

    Examples:
        >>> from csar_torchrl.envs.real.epick_server import EPickLoopbackServer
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
        retries_on_unreadable: int = 3,
        connect: bool = True,
        **logic_kwargs,
    ):
        super().__init__(**logic_kwargs)
        self.host, self.port, self.timeout = host, int(port), float(timeout)
        self.retries_on_unreadable = int(retries_on_unreadable)
        self._sock: socket.socket | None = None
        self._buf = b""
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
        self._sock.settimeout(self.timeout)
        self._buf = b""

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

    def _read_line(self) -> str:
        """One reply: up to a newline, or what arrived before the line went quiet."""
        assert self._sock is not None
        deadline = time.monotonic() + self.timeout
        while b"\n" not in self._buf:
            if self._buf:
                self._sock.settimeout(0.02)  # a reply without newline: wait briefly for more
            try:
                chunk = self._sock.recv(1024)
            except TimeoutError:
                if self._buf:
                    break
                if time.monotonic() >= deadline:
                    raise self._dropped(f"no reply within {self.timeout} s") from None
                continue
            except OSError as err:
                raise self._dropped(str(err)) from err
            finally:
                if self._sock is not None:
                    self._sock.settimeout(self.timeout)
            if not chunk:
                raise self._dropped("closed by the peer")
            self._buf += chunk
        line, sep, rest = self._buf.partition(b"\n")
        self._buf = rest if sep else b""
        return line.decode("ascii", errors="replace").strip()

    def _transact(self, command: str) -> str:
        with self._lock:
            if self._sock is None:
                raise self._dropped("not connected")
            try:
                self._sock.sendall((command + "\n").encode("ascii"))
            except OSError as err:
                raise self._dropped(str(err)) from err
            return self._read_line()

    def set_vars(self, **values: int) -> None:
        """``SET A 1 B 2`` -> expect ``ack``."""
        cmd = "SET " + " ".join(f"{k} {int(v)}" for k, v in values.items())
        reply = self._transact(cmd)
        if reply != "ack":
            raise GripperError(f"EPick answered {reply!r} to {cmd!r} instead of 'ack'.")

    def get_var(self, name: str) -> int:
        """``GET VAR`` -> ``VAR value``; retries ``?`` replies, then raises."""
        for _ in range(self.retries_on_unreadable + 1):
            reply = self._transact(f"GET {name}")
            if reply.startswith("?"):
                time.sleep(self.poll_interval)
                continue
            parts = reply.split()
            if len(parts) != 2 or parts[0] != name:
                raise GripperError(f"EPick answered {reply!r} to 'GET {name}'.")
            try:
                return int(parts[1])
            except ValueError as err:
                raise GripperError(f"EPick answered {reply!r} to 'GET {name}'.") from err
        raise GripperError(
            f"EPick answered '?' (unreadable) to 'GET {name}' {self.retries_on_unreadable + 1} "
            "times; the gripper may not be activated or connected to the tool flange."
        )


# ---------------------------------------------------------------------------- Modbus RTU
#: Robotiq register map: robot-output (commands) from 0x03E8, robot-input (status) from 0x07D0.
MODBUS_OUTPUT_ADDRESS = 0x03E8
MODBUS_INPUT_ADDRESS = 0x07D0


def encode_output_registers(state: dict) -> list[int]:
    """Pack the command bytes into three 16-bit registers (big-endian byte pairs).

    Byte 0 = ACT | MOD<<1 | GTO<<3 (ATR<<4), bytes 1-2 reserved, byte 3 = PR, byte 4 = SP,
    byte 5 = FR.

    Examples:
        >>> encode_output_registers({"ACT": 1, "MOD": 1, "GTO": 1, "PR": 0, "SP": 20, "FR": 75})
        [2816, 0, 5195]
    """
    b0 = (int(state.get("ACT", 0)) & 1) | ((int(state.get("MOD", 0)) & 3) << 1)
    b0 |= (int(state.get("GTO", 0)) & 1) << 3
    b0 |= (int(state.get("ATR", 0)) & 1) << 4
    bytes_ = [b0, 0, 0, int(state.get("PR", 0)) & 0xFF, int(state.get("SP", 0)) & 0xFF,
              int(state.get("FR", 0)) & 0xFF]
    return [(bytes_[i] << 8) | bytes_[i + 1] for i in (0, 2, 4)]


def decode_input_registers(registers) -> dict:
    """Unpack the three status registers.

    Byte 0 = ACT | MOD<<1 | GTO<<3 | STA<<4 | OBJ<<6, byte 1 = VAS, byte 2 = FLT, byte 3 = PR
    echo, byte 4 = PO, byte 5 reserved.

    Examples:
        >>> decode_input_registers([(0b10111011 << 8) | 0, 0, 0])["OBJ"]
        2
    """
    b = []
    for r in registers:
        b += [(int(r) >> 8) & 0xFF, int(r) & 0xFF]
    return {
        "ACT": b[0] & 1, "MOD": (b[0] >> 1) & 3, "GTO": (b[0] >> 3) & 1,
        "STA": (b[0] >> 4) & 3, "OBJ": (b[0] >> 6) & 3, "VAS": b[1] & 3, "FLT": b[2],
        "PR": b[3], "PO": b[4],
    }


class EPickModbusGripper(_EPickLogic):
    """Robotiq EPick over Modbus RTU (USB/RS-485 adapter) via ``pymodbus``.

    Args:
        port: serial device, e.g. ``"/dev/ttyUSB0"``.

    Keyword Args:
        slave_id: the gripper's Modbus unit id (Robotiq default 9).
        baudrate: 115200 (Robotiq default; 8N1).
        client: an already-built client with ``read_input_registers``/``write_registers``
            (pymodbus's API); by default ``pymodbus.client.ModbusSerialClient`` is created.
        grip_pressure, min_vacuum, release_pressure: PR/FR values.
    """

    def __init__(
        self,
        port: str = "/dev/ttyUSB0",
        *,
        slave_id: int = 9,
        baudrate: int = 115200,
        timeout: float = 1.0,
        client=None,
        **logic_kwargs,
    ):
        super().__init__(**logic_kwargs)
        self.slave_id = int(slave_id)
        if client is None:
            pm = require("pymodbus.client")
            client = pm.ModbusSerialClient(
                port=port, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=timeout
            )
            if not client.connect():
                raise GripperError(
                    f"cannot open the EPick Modbus RTU port {port} at {baudrate} baud; check the "
                    "USB/RS-485 adapter, permissions (dialout group) and the gripper's power."
                )
        self.client = client
        self._command = {"ACT": 0, "MOD": 0, "GTO": 0, "ATR": 0, "PR": 0, "SP": 0, "FR": 0}
        self._unit_kw = self._detect_unit_kwarg(client)

    @staticmethod
    def _detect_unit_kwarg(client) -> str:
        """pymodbus renamed ``slave=`` to ``device_id=`` (3.10); use whichever exists."""
        import inspect

        try:
            params = inspect.signature(client.write_registers).parameters
        except (TypeError, ValueError):
            return "slave"
        for name in ("device_id", "slave", "unit"):
            if name in params:
                return name
        return "slave"

    def _ok(self, response, what: str):
        if response is None or (hasattr(response, "isError") and response.isError()):
            raise GripperError(f"EPick Modbus {what} failed: {response!r}.")
        return response

    def set_vars(self, **values: int) -> None:
        """Update the command bytes and write all three output registers (FC16)."""
        self._command.update({k: int(v) for k, v in values.items()})
        regs = encode_output_registers(self._command)
        self._ok(
            self.client.write_registers(MODBUS_OUTPUT_ADDRESS, regs, **{self._unit_kw:
                                                                       self.slave_id}),
            "write_registers",
        )

    def get_var(self, name: str) -> int:
        """Read the three status registers (FC04) and return one field."""
        rr = self._ok(
            self.client.read_input_registers(
                MODBUS_INPUT_ADDRESS, count=3, **{self._unit_kw: self.slave_id}
            ),
            "read_input_registers",
        )
        status = decode_input_registers(rr.registers)
        if name not in status:
            raise ValueError(f"unknown EPick status field {name!r}; one of {sorted(status)}.")
        return status[name]

    def close(self) -> None:
        """Close the serial port."""
        close = getattr(self.client, "close", None)
        if close is not None:
            close()


# ---------------------------------------------------------------------------- valve
class ToolDigitalOutputGripper(GripperDriver):
    """A vacuum ejector/valve switched by a UR tool (or standard) digital output.

    Object detection comes from a vacuum switch on a digital input, if wired; otherwise it is
    unknown and :meth:`grip` returns True (say so in your results: the reward then needs a
    vision check).

    Args:
        robot_ip: the controller's IP (ur_rtde's ``RTDEIOInterface`` and
            ``RTDEReceiveInterface`` are opened), unless ``io``/``receive`` are given.

    Keyword Args:
        output: digital output index driving the valve.
        tool_output: True for the tool connector's output, False for a standard output.
        sensor_input: digital input index of a vacuum switch (None if absent).
        sensor_tool_input: True if that input is on the tool connector.
        settle_time: seconds to wait after switching before reading the sensor.
        io, receive: pre-built ur_rtde interfaces (tests, or sharing a connection).
    """

    def __init__(
        self,
        robot_ip: str | None = None,
        *,
        output: int = 0,
        tool_output: bool = True,
        sensor_input: int | None = None,
        sensor_tool_input: bool = True,
        settle_time: float = 0.3,
        io=None,
        receive=None,
    ):
        if io is None or (sensor_input is not None and receive is None):
            if robot_ip is None:
                raise ValueError("ToolDigitalOutputGripper needs robot_ip (or io= and receive=).")
            if io is None:
                io = require("rtde_io").RTDEIOInterface(robot_ip)
            if sensor_input is not None and receive is None:
                receive = require("rtde_receive").RTDEReceiveInterface(robot_ip)
        self.io, self.receive = io, receive
        self.output, self.tool_output = int(output), bool(tool_output)
        self.sensor_input, self.sensor_tool_input = sensor_input, bool(sensor_tool_input)
        self.settle_time = float(settle_time)
        self._on = False

    def _set(self, value: bool) -> None:
        fn = self.io.setToolDigitalOut if self.tool_output else self.io.setStandardDigitalOut
        ok = fn(self.output, bool(value))
        if ok is False:
            raise GripperError(
                f"ur_rtde refused to set {'tool' if self.tool_output else 'standard'} digital "
                f"output {self.output} to {value}; check the RTDE connection and that the output "
                "is not controlled by another program."
            )
        self._on = bool(value)

    def activate(self, *, timeout: float = 5.0) -> None:
        """Start with the valve closed."""
        self._set(False)

    def grip(self, *, timeout: float = 2.0) -> bool:
        """Open the valve; True if the vacuum switch closes (or no switch is wired)."""
        self._set(True)
        if self.sensor_input is None:
            time.sleep(min(self.settle_time, timeout))
            return True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.object_detected():
                return True
            time.sleep(0.01)
        return False

    def release(self, *, timeout: float = 2.0) -> None:
        """Close the valve."""
        self._set(False)
        time.sleep(min(self.settle_time, timeout))

    def object_detected(self) -> bool:
        """The vacuum switch, or the valve state if no switch is wired."""
        if self.sensor_input is None:
            return self._on
        if self.sensor_tool_input:
            return bool(self.receive.getDigitalInState(16 + int(self.sensor_input)))
        return bool(self.receive.getDigitalInState(int(self.sensor_input)))

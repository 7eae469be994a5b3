"""EPick drivers against the URCap-protocol loopback server and a register-level Modbus fake."""

from __future__ import annotations

import socket
import time

import pytest

from csar_torchrl.envs.real.epick import (
    MODBUS_INPUT_ADDRESS,
    MODBUS_OUTPUT_ADDRESS,
    EPickModbusGripper,
    EPickSocketGripper,
    ToolDigitalOutputGripper,
    decode_input_registers,
    encode_output_registers,
)
from csar_torchrl.envs.real.epick_server import EPickLoopbackServer
from csar_torchrl.envs.real.interfaces import GripperError


def _raw(port: int, line: str) -> str:
    with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
        s.sendall((line + "\n").encode())
        return s.recv(1024).decode().strip()


def test_server_speaks_the_urcap_protocol():
    with EPickLoopbackServer() as server:
        assert _raw(server.port, "SET ACT 1") == "ack"
        assert _raw(server.port, "GET ACT") == "ACT 1"
        assert _raw(server.port, "GET NOPE") == "?"
        assert _raw(server.port, "SET STA 3") == "?"  # read-only


@pytest.mark.parametrize("newline", [True, False])
def test_activate_and_object_detected(newline):
    with EPickLoopbackServer(object_present=True, newline=newline) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate(timeout=2.0)
            assert g.get_var("STA") == 3
            assert g.grip(timeout=1.0) is True
            assert g.object_detected()
            g.release(timeout=1.0)
            assert not g.object_detected()
        assert any(c.startswith("SET") and "GTO 1" in c for c in server.commands)


def test_grip_timeout_without_object():
    with EPickLoopbackServer(object_present=False) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate()
            t0 = time.monotonic()
            assert g.grip(timeout=0.3) is False  # the gripper's own SP timeout -> OBJ 3
            assert 0.25 <= time.monotonic() - t0 < 1.5
            assert not g.object_detected()


def test_grip_times_out_when_gripper_never_settles():
    with EPickLoopbackServer(stuck_regulating=True) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate()
            t0 = time.monotonic()
            assert g.grip(timeout=0.2) is False
            assert time.monotonic() - t0 < 2.0


def test_question_mark_replies_raise_after_retries():
    with EPickLoopbackServer(unreadable={"OBJ"}) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port, retries_on_unreadable=2) as g:
            with pytest.raises(GripperError, match=r"'\?'.*GET OBJ.*3 times"):
                g.object_detected()
            assert sum(c == "GET OBJ" for c in server.commands) == 3


def test_activation_timeout_is_a_clear_error():
    with EPickLoopbackServer(activation_time=10.0) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            with pytest.raises(GripperError, match="operational"):
                g.activate(timeout=0.2)


def test_dropped_connection_is_a_clear_error():
    with EPickLoopbackServer(drop_after=3) as server:
        g = EPickSocketGripper("127.0.0.1", port=server.port, timeout=1.0)
        with pytest.raises(GripperError, match="dropped"):
            for _ in range(10):
                g.get_var("ACT")
        with pytest.raises(GripperError, match="dropped.*not connected"):
            g.get_var("ACT")
    with EPickLoopbackServer() as server:
        g = EPickSocketGripper("127.0.0.1", port=server.port, timeout=1.0)
        g.activate()
        server.drop_connections()
        with pytest.raises(GripperError, match="dropped"):
            g.grip()


def test_connection_refused_names_the_urcap():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(GripperError, match="URCap"):
        EPickSocketGripper("127.0.0.1", port=port, timeout=0.5)


class FakeModbusEPick:
    """Register-level EPick: decodes the robot-output registers, encodes the status ones."""

    class _Resp:
        def __init__(self, registers=None, error=False):
            self.registers = registers or []
            self._error = error

        def isError(self):  # noqa: N802 - pymodbus API
            return self._error

    def __init__(self):
        self.writes = []
        self.cmd = {}

    def write_registers(self, address, values, *, device_id=1):
        assert address == MODBUS_OUTPUT_ADDRESS and device_id == 9 and len(values) == 3
        self.writes.append(list(values))
        b = []
        for r in values:
            b += [r >> 8, r & 0xFF]
        self.cmd = {"ACT": b[0] & 1, "MOD": (b[0] >> 1) & 3, "GTO": (b[0] >> 3) & 1,
                    "PR": b[3], "SP": b[4], "FR": b[5]}
        return self._Resp()

    def read_input_registers(self, address, *, count, device_id=1):
        assert address == MODBUS_INPUT_ADDRESS and count == 3
        act = self.cmd.get("ACT", 0)
        sta = 3 if act else 0
        grip = self.cmd.get("GTO") == 1 and self.cmd.get("PR", 255) < 100
        obj = 2 if (grip and sta == 3) else 3
        b0 = act | (self.cmd.get("MOD", 0) << 1) | (self.cmd.get("GTO", 0) << 3) | (sta << 4)
        b0 |= obj << 6
        return self._Resp([(b0 << 8) | (1 if grip else 0), 0, (self.cmd.get("PR", 0) << 8)])


def test_modbus_gripper_register_encoding():
    fake = FakeModbusEPick()
    g = EPickModbusGripper(client=fake)
    g.activate(timeout=1.0)
    assert g.grip(timeout=0.5) is True
    # grip wrote ACT=1, MOD=1, GTO=1, PR=0, SP=5, FR=75
    assert fake.writes[-1] == encode_output_registers(
        {"ACT": 1, "MOD": 1, "GTO": 1, "PR": 0, "SP": 5, "FR": 75})
    assert decode_input_registers(fake.read_input_registers(
        MODBUS_INPUT_ADDRESS, count=3, device_id=9).registers)["OBJ"] == 2
    g.release(timeout=0.5)
    assert not g.object_detected()


def test_modbus_error_response_raises():
    fake = FakeModbusEPick()
    fake.read_input_registers = lambda *a, **k: FakeModbusEPick._Resp(error=True)
    g = EPickModbusGripper(client=fake)
    with pytest.raises(GripperError, match="read_input_registers failed"):
        g.object_detected()


def test_tool_output_valve_gripper():
    class IO:
        def __init__(self):
            self.calls = []

        def setToolDigitalOut(self, i, v):  # noqa: N802 - ur_rtde API
            self.calls.append((i, v))
            return True

    class Receive:
        def __init__(self, io):
            self.io = io

        def getDigitalInState(self, i):  # noqa: N802 - ur_rtde API
            return i == 16 and bool(self.io.calls and self.io.calls[-1][1])

    io = IO()
    g = ToolDigitalOutputGripper(io=io, receive=Receive(io), output=1, sensor_input=0,
                                 settle_time=0.0)
    g.activate()
    assert g.grip(timeout=0.2) is True and g.object_detected()
    g.release()
    assert io.calls == [(1, False), (1, True), (1, False)] and not g.object_detected()

    io.setToolDigitalOut = lambda i, v: False  # ur_rtde returns False on failure
    with pytest.raises(GripperError, match="refused"):
        g.grip()


def test_bad_pressure_values_are_rejected():
    with pytest.raises(ValueError, match="grip_pressure"):
        EPickSocketGripper("127.0.0.1", grip_pressure=150, connect=False)

"""EPick drivers against the URCap-protocol loopback server (variable names and reply format from
the public sources, see ``epick_server``), the real pymodbus serial client against an RTU slave on
a pseudo-terminal, and hostile peers (dribbled replies, endless bytes without newline)."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from csar_torchrl.envs.real.drivers.epick import EPickLogic, EPickSocketGripper
from csar_torchrl.envs.real.drivers.epick_modbus import (
    MODBUS_INPUT_ADDRESS,
    EPickModbusGripper,
    decode_input_registers,
    encode_output_registers,
)
from csar_torchrl.envs.real.drivers.valve_gripper import ToolDigitalOutputGripper
from csar_torchrl.envs.real.interfaces import GripperError
from tests.envs.real.drivers.epick_server import EPickLoopbackServer, EPickRTUSlave, crc16_modbus
from tests.fake_clock import FakeClock


def _raw(port: int, line: str) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
        s.sendall((line + "\n").encode())
        return s.recv(1024)


# ---------------------------------------------------------------------------- URCap protocol
def test_server_speaks_the_urcap_variable_names_and_rejects_the_old_ones():
    with EPickLoopbackServer() as server:
        assert _raw(server.port, "SET ACT 1") == b"ack"  # no newline, as the URCap sends it
        assert _raw(server.port, "SET POS 0 SPE 20 FOR 75 GTO 1") == b"ack"
        assert _raw(server.port, "GET ACT") == b"ACT 1\n"
        assert _raw(server.port, "GET FOR") == b"FOR 75\n"
        for old in ("SET PR 0", "SET SP 20", "SET FR 75", "GET PR", "GET PO", "GET VAS"):
            assert _raw(server.port, old) == b"?", old
        assert _raw(server.port, "SET STA 3") == b"?"  # read-only
        assert _raw(server.port, "SET POS 300") == b"?"  # out of range


def test_grip_sends_pos_spe_for_and_reads_pre_obj():
    with EPickLoopbackServer(object_present=True) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate(timeout=2.0)
            assert g.grip(timeout=1.0) is True
            status = g.status()
            assert status["PRE"] == 0 and status["POS"] == 0 and status["OBJ"] == 2
        grip_cmd = next(c for c in server.commands if c.startswith("SET") and "POS 0" in c)
        assert grip_cmd == "SET MOD 1 POS 0 SPE 10 FOR 75 GTO 1"
        assert "GET PRE" in server.commands
        assert not any(w in c.split() for c in server.commands for w in ("PR", "SP", "FR", "PO"))


@pytest.mark.parametrize("ack_newline,get_newline", [(False, True), (True, True), (False, False)])
def test_activate_grip_release_with_each_line_ending(ack_newline, get_newline):
    with EPickLoopbackServer(object_present=True, ack_newline=ack_newline,
                             get_newline=get_newline) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate(timeout=2.0)
            assert g.get_var("STA") == 3
            assert g.grip(timeout=1.0) is True
            assert g.object_detected()
            g.release(timeout=1.0)
            assert not g.object_detected()
            assert g.get_var("PRE") == 255


def test_grip_waits_for_the_request_echo_instead_of_reading_a_stale_obj():
    # after a release OBJ reads 3 ("no object") until the gripper takes the next request
    with EPickLoopbackServer(object_present=True, request_latency=0.15) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate(timeout=2.0)
            assert g.grip(timeout=1.0) is True
            g.release(timeout=1.0)
            assert g.grip(timeout=1.0) is True
            assert g.grip(timeout=1.0) is True  # PRE already 0: an atmospheric request first


class _ClockedEPick(EPickLogic):
    """The EPick registers on a fake clock: a request is echoed at once; after a grip request
    ``OBJ`` reads 0 (regulating) for the gripper's own timeout ``SPE`` (0.1 s units), then 3 (no
    object), or 0 for ever when ``stuck_regulating``."""

    def __init__(self, clock: FakeClock, *, stuck_regulating: bool = False):
        super().__init__(clock=clock, sleep=clock.sleep)
        self.clock, self.stuck_regulating = clock, stuck_regulating
        self.regs = {"ACT": 0, "MOD": 0, "GTO": 0, "STA": 0, "OBJ": 3, "FLT": 0, "PRE": 100,
                     "POS": 100, "SPE": 0, "FOR": 100}
        self.requested_at = clock()

    def set_vars(self, **values: int) -> None:
        self.regs.update(values)
        if values.get("ACT") == 1:
            self.regs["STA"] = 3
        if "POS" in values:
            self.regs["PRE"], self.regs["OBJ"] = values["POS"], 0
            self.requested_at = self.clock()

    def get_var(self, name: str) -> int:
        if name == "OBJ" and self.regs["PRE"] < 100 and not self.stuck_regulating:
            if self.clock() - self.requested_at >= self.regs["SPE"] / 10:
                return 3
        return self.regs[name]


def test_grip_without_object_ends_at_the_grippers_own_timeout():
    clock = FakeClock()
    g = _ClockedEPick(clock)
    g.activate()
    t0 = clock()
    assert g.grip(timeout=0.3) is False  # SPE = 3: OBJ 3 after 0.3 s of regulating
    assert g.regs["SPE"] == 3
    assert clock() - t0 == pytest.approx(0.3, abs=g.poll_interval + 1e-9)
    assert not g.object_detected()


def test_grip_times_out_when_gripper_never_settles():
    clock = FakeClock()
    g = _ClockedEPick(clock, stuck_regulating=True)
    g.activate()
    t0 = clock()
    assert g.grip(timeout=0.2) is False  # the driver's deadline: timeout + 0.5 s
    assert clock() - t0 == pytest.approx(0.7, abs=g.poll_interval + 1e-9)


def test_activate_and_release_deadlines_are_on_the_injected_clock():
    clock = FakeClock()
    g = _ClockedEPick(clock)
    g.set_vars = lambda **values: None  # a gripper that takes no request
    with pytest.raises(GripperError, match="within 0.5 s"):
        g.activate(timeout=0.5)
    assert sum(clock.sleeps) == pytest.approx(0.5, abs=g.poll_interval + 1e-9)
    clock.sleeps.clear()
    with pytest.raises(GripperError, match="PRE never echoed"):
        g.release(timeout=0.4)
    assert sum(clock.sleeps) == pytest.approx(0.4, abs=g.poll_interval + 1e-9)


def test_question_mark_values_are_retried_then_raise():
    with EPickLoopbackServer(unreadable={"OBJ"}) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port, retries_on_unreadable=2) as g:
            with pytest.raises(GripperError, match=r"'OBJ \?'.*GET OBJ.*3 times"):
                g.object_detected()
            assert sum(c == "GET OBJ" for c in server.commands) == 3


def test_unknown_variable_is_a_clear_error_not_retried():
    with EPickLoopbackServer() as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            with pytest.raises(GripperError, match="does not know 'PO'"):
                g.get_var("PO")
            with pytest.raises(GripperError, match="instead of 'ack'"):
                g.set_vars(PR=0)
            assert g.get_var("ACT") == 0  # the connection is still in step
        assert sum(c == "GET PO" for c in server.commands) == 1


def test_activation_timeout_is_a_clear_error():
    with EPickLoopbackServer(activation_time=10.0) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            with pytest.raises(GripperError, match="operational"):
                g.activate(timeout=0.2)


# ---------------------------------------------------------------------------- hostile peers
def test_replies_dribbled_with_gaps_longer_than_20ms_stay_in_step():
    with EPickLoopbackServer(object_present=True, reply_gap=0.03, grip_time=0.0) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port) as g:
            g.activate(timeout=5.0)
            assert g.grip(timeout=2.0) is True
            for name, value in (("ACT", 1), ("MOD", 1), ("FOR", 75), ("PRE", 0), ("OBJ", 2)):
                assert g.get_var(name) == value
            g.release(timeout=3.0)
            assert g.get_var("PRE") == 255


def test_dribbled_replies_without_newline_end_at_the_quiet_gap():
    with EPickLoopbackServer(reply_gap=0.03, get_newline=False) as server:
        with EPickSocketGripper("127.0.0.1", port=server.port, quiet_gap=0.1) as g:
            g.set_vars(ACT=1, FOR=75)
            assert [g.get_var("FOR"), g.get_var("ACT"), g.get_var("FOR")] == [75, 1, 75]


def test_endless_bytes_without_newline_raise_within_the_timeout():
    with EPickLoopbackServer(flood=True) as server:
        g = EPickSocketGripper("127.0.0.1", port=server.port, timeout=0.5)
        t0 = time.monotonic()
        with pytest.raises(GripperError, match="without a complete reply"):
            g.get_var("STA")
        assert time.monotonic() - t0 < 1.0
        with pytest.raises(GripperError, match="not connected"):
            g.get_var("STA")


class _DripServer:
    """Answers every command with one byte every ``interval`` s, forever, never a newline."""

    def __init__(self, interval: float):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.interval = interval
        self.stop = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        conn, _ = self.sock.accept()
        conn.recv(64)
        try:
            while not self.stop.is_set():
                conn.sendall(b"S")
                time.sleep(self.interval)
        except OSError:
            pass
        finally:
            conn.close()


def test_a_slow_drip_without_newline_hits_the_total_deadline():
    drip = _DripServer(0.02)  # 25 bytes in 0.5 s: under the size bound, so the deadline acts
    try:
        g = EPickSocketGripper("127.0.0.1", port=drip.port, timeout=0.5)
        t0 = time.monotonic()
        with pytest.raises(GripperError, match=r"no complete reply within 0.5 s; got only b'S+"):
            g.get_var("STA")
        # the socket's real timeout: a deadline per byte instead of per reply would never end
        assert time.monotonic() - t0 < 5.0
    finally:
        drip.stop.set()
        drip.sock.close()


class _FloodServer:
    """Floods the client with bytes it never asked for: from the connection on
    (``answer_first=False``), or after answering the first ``GET`` properly (between commands)."""

    def __init__(self, *, answer_first: bool):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.answer_first = answer_first
        self.stop = threading.Event()
        self.sent = 0
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        conn, _ = self.sock.accept()
        try:
            if self.answer_first:
                conn.recv(64)
                conn.sendall(b"STA 3\n")
                time.sleep(0.05)  # the client has its reply before the flood starts
            while not self.stop.is_set():
                conn.sendall(b"OBJ 2\n" * 700)
                self.sent += 4200
        except OSError:
            pass
        finally:
            conn.close()

    def close(self):
        self.stop.set()
        self.sock.close()


@pytest.mark.parametrize("answer_first", [False, True], ids=["before", "between"])
def test_a_peer_flooding_before_or_between_commands_is_dropped_at_once(answer_first):
    flood = _FloodServer(answer_first=answer_first)
    try:
        g = EPickSocketGripper("127.0.0.1", port=flood.port, timeout=1.0)
        if answer_first:
            assert g.get_var("STA") == 3
        time.sleep(0.1)  # the flood is under way
        t0 = time.monotonic()
        with pytest.raises(GripperError, match="unrequested bytes"):
            g.get_var("OBJ")
        assert time.monotonic() - t0 < 1.0
        assert g._sock is None and len(g._buf) <= 4 * 64 + 1  # bounded, then closed
        with pytest.raises(GripperError, match="not connected"):
            g.get_var("OBJ")
    finally:
        flood.close()


class _OneReplyServer:
    """Answers every command with the same ``reply``."""

    def __init__(self, reply: bytes):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.reply = reply
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        conn, _ = self.sock.accept()
        with conn:
            while conn.recv(64):
                conn.sendall(self.reply)


@pytest.mark.parametrize("value", ["0_2", "+2", "-7", "2.0", "1e2", "256", "0002", "٣"])
def test_get_var_accepts_only_an_unsigned_byte(value):
    server = _OneReplyServer(f"OBJ {value}\n".encode())
    try:
        g = EPickSocketGripper("127.0.0.1", port=server.port, timeout=1.0)
        with pytest.raises(GripperError, match="not a register value"):
            g.get_var("OBJ")
        g.close()
    finally:
        server.sock.close()


@pytest.mark.parametrize("kw", [{"timeout": float("nan")}, {"timeout": float("inf")},
                                {"timeout": 0.0}, {"timeout": -1.0}, {"timeout": "soon"},
                                {"quiet_gap": float("nan")}, {"timeout": 0.1, "quiet_gap": 0.5}])
def test_non_finite_or_bad_timeouts_are_refused_before_connecting(kw):
    with pytest.raises(ValueError, match="timeout|quiet_gap"):
        EPickSocketGripper("127.0.0.1", port=1, connect=False, **kw)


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


# ---------------------------------------------------------------------------- Modbus RTU
def test_crc_and_the_reset_frame_match_robotiqs_documented_bytes():
    # Robotiq's manuals give the reset request "09 10 03 E8 00 03 06 00 00 00 00 00 00 73 30"
    assert crc16_modbus(bytes.fromhex("091003E8000306000000000000")) == bytes.fromhex("7330")
    assert encode_output_registers({"ACT": 0}) == [0, 0, 0]


def test_real_pymodbus_serial_client_against_an_rtu_slave_on_a_pty():
    with EPickRTUSlave(object_present=True) as slave:
        g = EPickModbusGripper(slave.port, timeout=0.5)
        try:
            g.activate(timeout=2.0)
            assert slave.frames[0] == bytes.fromhex("091003E80003060000000000007330")
            assert g.grip(timeout=1.0) is True
            assert g.status()["OBJ"] == 2 and g.get_var("PRE") == 0
            g.release(timeout=1.0)
            assert not g.object_detected() and g.get_var("PRE") == 255
            grip_frames = [f for f in slave.frames if f[1] == 0x10 and f[7] == 0x0B and f[10] == 0]
            assert grip_frames[0][7:13] == bytes([0x0B, 0, 0, 0, 10, 75])  # ACT|MOD|GTO, POS...
        finally:
            g.close()


def test_pymodbus_no_response_is_a_gripper_error():
    with EPickRTUSlave(slave_id=9) as slave:
        g = EPickModbusGripper(slave.port, slave_id=3, timeout=0.2, retries=0)
        try:
            t0 = time.monotonic()
            with pytest.raises(GripperError, match="ModbusIOException.*unit id is 3"):
                g.object_detected()
            assert time.monotonic() - t0 < 2.0
        finally:
            g.close()


def test_missing_serial_port_is_a_gripper_error():
    with pytest.raises(GripperError, match="/dev/nonexistent-epick"):
        EPickModbusGripper("/dev/nonexistent-epick", timeout=0.2)


def test_modbus_error_response_raises():
    class ErrorResponse:
        registers: list = []

        def isError(self):  # noqa: N802 - pymodbus API
            return True

    class Client:
        def read_input_registers(self, address, *, count, device_id=1):
            assert address == MODBUS_INPUT_ADDRESS and count == 3 and device_id == 9
            return ErrorResponse()

        def write_registers(self, address, values, *, device_id=1):
            return ErrorResponse()

    g = EPickModbusGripper(client=Client())
    with pytest.raises(GripperError, match="read_input_registers failed"):
        g.object_detected()


def test_status_byte_layout():
    # byte 0 = ACT|MOD<<1|GTO<<3|STA<<4|OBJ<<6, byte 2 = FLT, byte 3 = PRE, byte 4 = POS
    regs = [(0b10111011 << 8) | 0x01, (0x05 << 8) | 0x00, (0x50 << 8) | 0x00]
    d = decode_input_registers(regs)
    assert d == {"ACT": 1, "MOD": 1, "GTO": 1, "STA": 3, "OBJ": 2, "VAS": 1, "FLT": 5,
                 "PRE": 0, "POS": 0x50}


# ---------------------------------------------------------------------------- valve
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

"""Loopback stand-ins for a Robotiq EPick: the URCap socket (port 63352) and a Modbus RTU slave.

Both serve one gripper model, :class:`EPickModel`, and both are written from public sources,
not from this package's client:

* **URCap socket** (:class:`EPickLoopbackServer`). Variable names: the Robotiq gripper URCap's
  URScript alias table (``ACT GTO ATR ARD FOR SPE OBJ STA FLT POS PRE``) and its
  ``rq_set_var``/``rq_get_var``; SDU's ur_rtde ``RobotiqGripper`` (``move_impl`` sends
  ``SET POS .. SPE .. FOR .. GTO 1`` and waits for ``GET PRE`` to echo ``POS``; ``dumpVars``
  reads ``ACT GTO FOR SPE POS STA PRE OBJ FLT``); a ROS AirPick/EPick URCap node (vacuum:
  ``POS`` = maximum vacuum request, ``FOR`` = minimum vacuum, ``SPE`` = timeout, ``MOD`` =
  automatic/advanced). Replies: a ``SET`` is answered ``ack`` with no newline (ur_rtde compares
  the reply to ``"ack"`` exactly; the URScript reads exactly three bytes); a ``GET`` is answered
  ``VAR value`` and a newline (ur_rtde's ``getVars`` splits several replies at ``\\n``); a
  value the gripper cannot give (e.g. during an emergency stop) is answered ``VAR ?`` (ur_rtde:
  "reading a variable does not return a value but a questionmark"). A name the URCap does not
  know (``PR``/``SP``/``FR``/``PO``/``VAS``, say) is answered ``?``: the sources do not show
  those bytes; what they do establish, and what the tests rely on, is that it is not ``ack``
  and carries no value.
* **Modbus RTU** (:class:`EPickRTUSlave`): slave 9, FC16 (write multiple registers) at 0x03E8
  and FC04 (read input registers) at 0x07D0, CRC-16/MODBUS, and the bit layout of PickNik's
  ``ros2_epick_gripper`` (``default_driver.cpp``, ``default_driver_utils.cpp``): command byte 0
  = ``rACT | rMOD << 1 | rGTO << 3 | rATR << 4``, byte 3 = maximum vacuum request, byte 4 =
  timeout (100 ms units), byte 5 = minimum vacuum; status byte 0 = ``gACT | gMOD << 1 | gGTO <<
  3 | gSTA << 4 | gOBJ << 6``, byte 1 = ``gVAS``, byte 2 = ``gFLT``, byte 3 = requested-pressure
  echo, byte 4 = actual pressure. Pressures are 0-255 kPa absolute (0 = -100 kPa, 100 =
  atmosphere).

The gripper model: activation takes ``activation_time``; a request (``GTO 1``) is taken
``request_latency`` after it was written (until then ``PRE`` still echoes the previous request,
as ur_rtde's wait on ``PRE`` assumes); a grip (``POS < 100``) reports ``OBJ 0`` while
regulating, then ``OBJ 2`` after ``grip_time`` if an object is present, or ``OBJ 3`` once the
gripper's own timeout ``SPE`` x 100 ms runs out; a release (``POS >= 100``) reports ``OBJ 3``.

Fault injection (socket server): variables answered ``VAR ?`` (``unreadable``), a connection
dropped after ``drop_after`` commands or at once (:meth:`EPickLoopbackServer.drop_connections`),
a gripper that never stops regulating (``stuck_regulating``), replies dribbled one byte every
``reply_gap`` seconds, and a peer that answers with an endless stream without newline
(``flood``).

The servers run in daemon threads so synchronous code can use them::

    with EPickLoopbackServer(object_present=True) as server:
        gripper = EPickSocketGripper("127.0.0.1", port=server.port)
"""

from __future__ import annotations

import asyncio
import os
import select
import threading
import time

#: URCap socket: variables a SET may write (SID: the gripper id the URCap preamble sets)
SETTABLE = ("ACT", "MOD", "GTO", "ATR", "ARD", "POS", "SPE", "FOR", "SID")
#: URCap socket: variables a GET may read (POS reads the *actual* pressure)
READABLE = ("ACT", "MOD", "GTO", "ATR", "ARD", "SPE", "FOR", "STA", "OBJ", "FLT", "PRE", "POS")

ATMOSPHERE = 100


class EPickModel:
    """The state machine of one EPick (thread-safe), in the gripper's own register terms.

    Keyword Args:
        object_present: whether a grip finds an object.
        activation_time, grip_time: seconds to activate / to seal on an object.
        request_latency: seconds before a written request is taken (``PRE`` echoes it).
        stuck_regulating: never leave ``OBJ 0`` after a grip request.
    """

    def __init__(
        self,
        *,
        object_present: bool = True,
        activation_time: float = 0.05,
        grip_time: float = 0.05,
        request_latency: float = 0.01,
        stuck_regulating: bool = False,
    ):
        self.object_present = bool(object_present)
        self.activation_time = float(activation_time)
        self.grip_time = float(grip_time)
        self.request_latency = float(request_latency)
        self.stuck_regulating = bool(stuck_regulating)
        #: the robot-output (command) side: rACT, rMOD, rGTO, rATR, rARD, rPR, rSP, rFR
        self.cmd = {"ACT": 0, "MOD": 0, "GTO": 0, "ATR": 0, "ARD": 0, "POS": 0, "SPE": 0,
                    "FOR": 0, "SID": 9}
        self.fault = 0
        self._activated_at: float | None = None
        self._written_at = 0.0
        self._taken = {"GTO": 0, "POS": 0, "SPE": 0}  # the request the gripper is executing
        self._taken_at: float | None = None
        self._lock = threading.RLock()

    def write(self, values: dict) -> None:
        """Write command variables (URCap names); unknown names raise ``KeyError``."""
        with self._lock:
            for k in values:
                if k not in SETTABLE:
                    raise KeyError(k)
            now = time.monotonic()
            if values.get("ACT") == 0:
                self._activated_at = None
                self.fault = 0
            elif values.get("ACT") == 1 and not self.cmd["ACT"]:
                self._activated_at = now
            self.cmd.update({k: int(v) & 0xFF for k, v in values.items()})
            if any(k in values for k in ("GTO", "POS", "SPE", "FOR", "MOD")):
                self._written_at = now

    def _sta(self, now: float) -> int:
        if not self.cmd["ACT"] or self._activated_at is None:
            return 0
        return 3 if now - self._activated_at >= self.activation_time else 1

    def _update(self, now: float) -> None:
        """Take the written request once ``request_latency`` has passed (gripper operational)."""
        if self._sta(now) != 3:
            self._taken, self._taken_at = {"GTO": 0, "POS": 0, "SPE": 0}, None
            return
        req = {k: self.cmd[k] for k in ("GTO", "POS", "SPE")}
        if req != self._taken and now - self._written_at >= self.request_latency:
            ready_at = (self._activated_at or 0.0) + self.activation_time
            self._taken = req
            self._taken_at = max(self._written_at + self.request_latency, ready_at)

    def read(self, name: str) -> int:
        """Read one variable (URCap names; ``POS`` = actual pressure, ``PRE`` = request echo)."""
        with self._lock:
            now = time.monotonic()
            self._update(now)
            if name == "STA":
                return self._sta(now)
            if name == "FLT":
                return self.fault
            if name == "PRE":
                return self._taken["POS"]
            if name == "OBJ":
                return self._obj(now)
            if name == "POS":
                held = self._obj(now) in (1, 2)
                return self._taken["POS"] if held and self._taken["POS"] < ATMOSPHERE else \
                    ATMOSPHERE
            if name == "VAS":
                if self._taken["GTO"] != 1 or self._sta(now) != 3:
                    return 0
                p = self._taken["POS"]
                return 1 if p < ATMOSPHERE else (2 if p == ATMOSPHERE else 3)
            if name in self.cmd:
                return int(self.cmd[name])
            raise KeyError(name)

    def _obj(self, now: float) -> int:
        t = self._taken
        if self._sta(now) != 3 or t["GTO"] != 1 or self._taken_at is None:
            return 3  # at rest, nothing held (a request not yet taken does not show)
        if t["POS"] >= ATMOSPHERE:  # releasing
            return 3
        if self.stuck_regulating:
            return 0
        elapsed = now - self._taken_at
        if self.object_present and elapsed >= self.grip_time:
            return 2
        if not self.object_present and elapsed >= t["SPE"] * 0.1:
            return 3
        return 0

    # ------------------------------------------------------------------ Modbus byte view
    def output_bytes(self, data: bytes) -> None:
        """Apply the six robot-output bytes written at 0x03E8 (PickNik's layout)."""
        b0 = data[0]
        self.write({"ACT": b0 & 0x01, "MOD": (b0 >> 1) & 0x03, "GTO": (b0 >> 3) & 0x01,
                    "ATR": (b0 >> 4) & 0x01, "POS": data[3], "SPE": data[4], "FOR": data[5]})

    def input_bytes(self) -> bytes:
        """The six robot-input (status) bytes read at 0x07D0 (PickNik's layout)."""
        with self._lock:
            b0 = (self.cmd["ACT"] & 1) | ((self.cmd["MOD"] & 3) << 1) | ((self.cmd["GTO"] & 1) << 3)
            b0 |= (self.read("STA") & 3) << 4
            b0 |= (self.read("OBJ") & 3) << 6
            return bytes([b0, self.read("VAS"), self.fault & 0x0F, self.read("PRE"),
                          self.read("POS"), 0])


class EPickLoopbackServer:
    """The Robotiq URCap gripper socket on ``127.0.0.1`` (ephemeral port by default).

    Keyword Args:
        port: TCP port (0 = pick a free one; see :attr:`port`).
        object_present, activation_time, grip_time, request_latency, stuck_regulating: the
            :class:`EPickModel`.
        unreadable: variable names answered ``VAR ?``.
        drop_after: close each connection after this many commands (None = never).
        ack_newline: end ``ack`` with a newline (the URCap does not; some proxies do).
        get_newline: end ``VAR value`` with a newline (the URCap does).
        reply_gap: send replies one byte at a time, this many seconds apart.
        flood: answer the first command with an endless stream of bytes without newline.

    Examples:
        >>> import socket
        >>> with EPickLoopbackServer() as server:
        ...     with socket.create_connection(("127.0.0.1", server.port)) as s:
        ...         _ = s.sendall(b"SET PR 0\\n")
        ...         s.recv(64)
        b'?'
    """

    def __init__(
        self,
        *,
        port: int = 0,
        object_present: bool = True,
        activation_time: float = 0.05,
        grip_time: float = 0.05,
        request_latency: float = 0.01,
        unreadable=(),
        drop_after: int | None = None,
        stuck_regulating: bool = False,
        ack_newline: bool = False,
        get_newline: bool = True,
        reply_gap: float = 0.0,
        flood: bool = False,
    ):
        self.model = EPickModel(object_present=object_present, activation_time=activation_time,
                                grip_time=grip_time, request_latency=request_latency,
                                stuck_regulating=stuck_regulating)
        self.unreadable = set(unreadable)
        self.drop_after = drop_after
        self.ack_newline = bool(ack_newline)
        self.get_newline = bool(get_newline)
        self.reply_gap = float(reply_gap)
        self.flood = bool(flood)
        self.commands: list[str] = []
        self._requested_port = int(port)
        self.port: int = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self._writers: set = set()
        self._ready = threading.Event()

    def handle(self, line: str) -> str:
        """The reply to one command line (without the line end)."""
        parts = line.split()
        if not parts:
            return "?"
        verb, args = parts[0], parts[1:]
        if verb == "SET" and args and len(args) % 2 == 0:
            try:
                values = {k: int(v) for k, v in zip(args[0::2], args[1::2], strict=True)}
            except ValueError:
                return "?"
            if any(k not in SETTABLE or not 0 <= v <= 255 for k, v in values.items()):
                return "?"
            self.model.write(values)
            return "ack" + ("\n" if self.ack_newline else "")
        if verb == "GET" and len(args) == 1:
            name = args[0]
            if name not in READABLE:
                return "?"
            end = "\n" if self.get_newline else ""
            if name in self.unreadable:
                return f"{name} ?{end}"
            return f"{name} {self.model.read(name)}{end}"
        return "?"

    # ----------------------------------------------------------------- asyncio server
    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        self._writers.add(writer)
        n = 0
        try:
            while True:
                raw = await reader.readline()
                if not raw:
                    break
                line = raw.decode("ascii", errors="replace").strip()
                self.commands.append(line)
                n += 1
                if self.drop_after is not None and n > self.drop_after:
                    break
                if self.flood:
                    while True:
                        writer.write(b"x" * 4096)
                        await writer.drain()
                        await asyncio.sleep(0.001)
                reply = self.handle(line).encode("ascii")
                if self.reply_gap > 0:
                    for i in range(len(reply)):
                        writer.write(reply[i:i + 1])
                        await writer.drain()
                        if i + 1 < len(reply):
                            await asyncio.sleep(self.reply_gap)
                else:
                    writer.write(reply)
                    await writer.drain()
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._writers.discard(writer)
            writer.close()

    async def _start(self):
        self._server = await asyncio.start_server(
            self._client, "127.0.0.1", self._requested_port
        )
        self.port = self._server.sockets[0].getsockname()[1]
        self._ready.set()

    def _run(self):
        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._start())
        self._loop.run_forever()
        self._server.close()
        for task in asyncio.all_tasks(self._loop):
            task.cancel()
        self._loop.run_until_complete(asyncio.sleep(0))
        self._loop.close()

    def start(self) -> EPickLoopbackServer:
        """Start serving in a background thread; returns self."""
        self._thread = threading.Thread(target=self._run, name="epick-loopback", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            raise RuntimeError("EPickLoopbackServer did not start within 5 s.")
        return self

    def drop_connections(self) -> None:
        """Close every open client connection now (simulates a cable/network drop)."""
        loop = self._loop
        if loop is None:
            return
        done = threading.Event()

        def _close():
            for w in list(self._writers):
                w.close()
            done.set()

        loop.call_soon_threadsafe(_close)
        done.wait(2.0)

    def stop(self) -> None:
        """Stop the server and its thread."""
        if self._loop is not None and self._thread is not None:
            self.drop_connections()
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5.0)
            self._loop = None
            self._thread = None

    def __enter__(self) -> EPickLoopbackServer:
        return self.start()

    def __exit__(self, *exc):
        self.stop()


# ---------------------------------------------------------------------------- Modbus RTU
def crc16_modbus(data: bytes) -> bytes:
    """CRC-16/MODBUS (poly 0xA001 reflected, init 0xFFFF), low byte first, as sent on the wire.

    Examples:
        >>> crc16_modbus(bytes.fromhex("091003E8000306000000000000")).hex()
        '7330'
    """
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return bytes([crc & 0xFF, crc >> 8])


class EPickRTUSlave:
    """An EPick Modbus RTU slave on the master side of a pseudo-terminal.

    Open the client on :attr:`port` (the pty's slave device, e.g. ``/dev/pts/7``) at any baud
    rate; the slave answers FC16 at 0x03E8 and FC04 at 0x07D0 for unit ``slave_id`` and stays
    silent for other units, bad CRCs and other addresses (a real RTU slave answers nothing it
    cannot trust). ``silent=True`` models a powered-off gripper.

    Keyword Args:
        slave_id: the unit id (Robotiq default 9).
        silent: never answer.
        **model_kwargs: the :class:`EPickModel`.

    Examples:
        >>> with EPickRTUSlave() as slave:
        ...     slave.port.startswith("/dev/")
        True
    """

    OUTPUT_ADDRESS = 0x03E8
    INPUT_ADDRESS = 0x07D0

    def __init__(self, *, slave_id: int = 9, silent: bool = False, **model_kwargs):
        self.model = EPickModel(**model_kwargs)
        self.slave_id = int(slave_id)
        self.silent = bool(silent)
        self.frames: list[bytes] = []
        self._master, self._slave = os.openpty()
        import tty

        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="epick-rtu", daemon=True)

    def _frame_length(self, buf: bytes) -> int | None:
        if len(buf) < 2:
            return None
        if buf[1] == 0x10:
            return 9 + buf[6] if len(buf) >= 7 else None
        return 8  # FC03/FC04/FC06 requests are 8 bytes

    def _reply(self, frame: bytes) -> bytes | None:
        if crc16_modbus(frame[:-2]) != frame[-2:] or frame[0] != self.slave_id or self.silent:
            return None
        fc, addr, qty = frame[1], int.from_bytes(frame[2:4], "big"), int.from_bytes(frame[4:6],
                                                                                   "big")
        if fc == 0x10 and addr == self.OUTPUT_ADDRESS and qty == 3 and frame[6] == 6:
            self.model.output_bytes(frame[7:13])
            body = frame[:6]
        elif fc == 0x04 and addr == self.INPUT_ADDRESS and 1 <= qty <= 3:
            data = self.model.input_bytes()[: 2 * qty]
            body = bytes([frame[0], 0x04, len(data)]) + data
        else:  # illegal function / address: Modbus exception response
            code = 0x01 if fc not in (0x04, 0x10) else 0x02
            body = bytes([frame[0], fc | 0x80, code])
        return body + crc16_modbus(body)

    def _run(self):
        buf = b""
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.05)
            if not r:
                if buf:  # RTU frames are delimited by silence: drop a stale partial frame
                    buf = b""
                continue
            try:
                buf += os.read(self._master, 256)
            except OSError:
                return
            while (n := self._frame_length(buf)) is not None and len(buf) >= n:
                frame, buf = buf[:n], buf[n:]
                self.frames.append(frame)
                reply = self._reply(frame)
                if reply is not None:
                    os.write(self._master, reply)

    def start(self) -> EPickRTUSlave:
        """Start answering in a background thread; returns self."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop and close the pseudo-terminal."""
        self._stop.set()
        self._thread.join(2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> EPickRTUSlave:
        return self.start()

    def __exit__(self, *exc):
        self.stop()

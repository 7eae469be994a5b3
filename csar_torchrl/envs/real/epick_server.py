"""A loopback asyncio server that speaks the Robotiq URCap gripper socket protocol.

It models an EPick well enough to test :class:`~csar_torchrl.envs.real.epick.EPickSocketGripper`
without hardware: activation takes ``activation_time``; a grip request (``GTO 1`` with ``PR <
100``) reports ``OBJ 0`` while regulating, then ``OBJ 2`` after ``grip_time`` if an object is
present, or ``OBJ 3`` once the gripper's own timeout ``SP`` x 100 ms runs out; a release reports
``OBJ 3``. Faults can be injected: variables answered ``?`` (``unreadable``), a connection
dropped after ``drop_after`` commands or at once (:meth:`drop_connections`), a gripper that never
stops regulating (``stuck_regulating``).

The server runs its own event loop in a daemon thread so synchronous code can use it::

    with EPickLoopbackServer(object_present=True) as server:
        gripper = EPickSocketGripper("127.0.0.1", port=server.port)
"""

from __future__ import annotations

import asyncio
import threading
import time


class EPickLoopbackServer:
    """URCap-protocol EPick model on ``127.0.0.1`` (ephemeral port by default).

    Keyword Args:
        port: TCP port (0 = pick a free one; see :attr:`port`).
        object_present: whether a grip finds an object.
        activation_time, grip_time: seconds the model takes to activate / to seal.
        unreadable: variable names answered with ``?``.
        drop_after: close each connection after this many commands (None = never).
        stuck_regulating: never leave ``OBJ 0`` after a grip request.
        newline: end replies with ``\n`` (False: bare ``ack`` / ``VAR value``, as some URCap
            versions send them).
    """

    READ_ONLY = ("STA", "OBJ", "VAS", "FLT", "PO")

    def __init__(
        self,
        *,
        port: int = 0,
        object_present: bool = True,
        activation_time: float = 0.05,
        grip_time: float = 0.05,
        unreadable=(),
        drop_after: int | None = None,
        stuck_regulating: bool = False,
        newline: bool = True,
    ):
        self.object_present = bool(object_present)
        self.activation_time = float(activation_time)
        self.grip_time = float(grip_time)
        self.unreadable = set(unreadable)
        self.drop_after = drop_after
        self.stuck_regulating = bool(stuck_regulating)
        self.newline = bool(newline)
        self.regs = {"ACT": 0, "MOD": 0, "GTO": 0, "PR": 0, "SP": 0, "FR": 0, "FLT": 0}
        self._activated_at: float | None = None
        self._request_at: float | None = None
        self.commands: list[str] = []
        self._requested_port = int(port)
        self.port: int = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self._writers: set = set()
        self._ready = threading.Event()
        self._lock = threading.Lock()

    # ----------------------------------------------------------------- gripper model
    def _value(self, name: str) -> int:
        now = time.monotonic()
        if name == "STA":
            if not self.regs["ACT"] or self._activated_at is None:
                return 0
            return 3 if now - self._activated_at >= self.activation_time else 1
        grip = self.regs["GTO"] == 1 and self.regs["PR"] < 100 and self._value("STA") == 3
        elapsed = now - self._request_at if self._request_at is not None else 0.0
        if name == "OBJ":
            if not grip:
                return 3
            if self.stuck_regulating:
                return 0
            if self.object_present and elapsed >= self.grip_time:
                return 2
            if not self.object_present and elapsed >= self.regs["SP"] * 0.1:
                return 3
            return 0
        if name == "VAS":
            if self.regs["GTO"] != 1 or self._value("STA") != 3:
                return 0
            if self.regs["PR"] < 100:
                return 1
            return 2 if self.regs["PR"] == 100 else 3
        if name == "PO":
            return self.regs["PR"] if grip and self.object_present else 100
        return int(self.regs[name])

    def _handle(self, line: str) -> str:
        parts = line.split()
        if not parts:
            return "?"
        verb, args = parts[0].upper(), parts[1:]
        with self._lock:
            if verb == "SET" and args and len(args) % 2 == 0:
                pairs = list(zip(args[0::2], args[1::2], strict=True))
                try:
                    values = {k.upper(): int(v) for k, v in pairs}
                except ValueError:
                    return "?"
                if any(k not in self.regs or k in self.READ_ONLY for k in values):
                    return "?"
                if values.get("ACT") == 1 and not self.regs["ACT"]:
                    self._activated_at = time.monotonic()
                if values.get("ACT") == 0:
                    self._activated_at = None
                if "GTO" in values or "PR" in values:
                    self._request_at = time.monotonic()
                self.regs.update(values)
                return "ack"
            if verb == "GET" and len(args) == 1:
                name = args[0].upper()
                if name in self.unreadable:
                    return "?"
                if name not in self.regs and name not in self.READ_ONLY:
                    return "?"
                return f"{name} {self._value(name)}"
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
                end = "\n" if self.newline else ""
                writer.write((self._handle(line) + end).encode("ascii"))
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
        # shutdown
        self._server.close()
        self._loop.run_until_complete(self._server.wait_closed())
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

"""One command for a one-machine distributed job: ``nproc`` ranks on 127.0.0.1 only.

:func:`launch` starts ``nproc`` copies of a Python script, one per rank, with ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``, ``MASTER_ADDR=127.0.0.1`` and a free
loopback ``MASTER_PORT`` in their environment (and :data:`LAUNCHED_ENV` set, so a rank knows
not to launch again). Rank 0 then opens the job's store itself, bound to 127.0.0.1
(:func:`~csar_torchrl.consensus.init_consensus_process_group`), unlike torchrun's store, which
listens on every interface. Each line a rank prints comes out prefixed ``[rank r]``; SIGINT /
SIGTERM are forwarded to every rank; when one rank fails the others are stopped (SIGTERM, then
SIGKILL after ``grace_s``) and :func:`launch` returns that rank's exit status.

``recipes/csar_distributed.py launch.nproc=4`` calls it; any script that calls
``init_consensus_process_group()`` can use it from the shell::

    python -m csar_torchrl.experiments.launch --nproc 4 train.py --my-flag
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import IO

__all__ = ["LAUNCHED_ENV", "free_loopback_port", "launch", "launched_rank"]

LAUNCHED_ENV = "CSAR_TORCHRL_LAUNCHED"  # set in every rank started by launch(): its world size
LOOPBACK = "127.0.0.1"


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago.

    Examples:
        >>> 0 < free_loopback_port() < 65536
        True
    """
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def launched_rank(environ: Mapping[str, str] | None = None) -> bool:
    """Whether this process is a rank that :func:`launch` started.

    Examples:
        >>> launched_rank({}), launched_rank({LAUNCHED_ENV: "4", "RANK": "1"})
        (False, True)
    """
    env = os.environ if environ is None else environ
    return LAUNCHED_ENV in env and "RANK" in env


def _pump(stream: IO[str], prefix: str, out: IO[str], lock: threading.Lock) -> None:
    for line in stream:
        with lock:
            out.write(prefix + line)
            out.flush()
    stream.close()


def _stop(procs: Sequence[subprocess.Popen], grace_s: float) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    end = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(max(end - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _status(code: int) -> int:
    return 128 - code if code < 0 else code  # killed by signal s: 128 + s, as a shell says


def launch(argv: Sequence[str], *, nproc: int, master_port: int | None = None,
           kill_on_failure: bool = True, grace_s: float = 5.0,
           env: Mapping[str, str] | None = None, out: IO[str] | None = None,
           poll_s: float = 0.1) -> int:
    """Runs ``python argv...`` as ``nproc`` ranks on 127.0.0.1; returns the job's exit status.

    Args:
        argv: the script and its arguments (``[path, *args]``), run with ``sys.executable``.

    Keyword Args:
        nproc: number of ranks (the world size).
        master_port: the store's port on 127.0.0.1 (default: a free one).
        kill_on_failure: stop every other rank as soon as one exits non-zero (``False`` keeps
            the survivors, for a degraded-mode run that goes on without the lost rank).
        grace_s: seconds between SIGTERM and SIGKILL when stopping ranks.
        env: the ranks' base environment (default ``os.environ``); launch variables inherited
            from an outer launcher (``TORCHELASTIC_*``, ``GROUP_RANK``, ...) are dropped.
        out: where the prefixed output goes (default ``sys.stdout``).
        poll_s: how often the ranks are checked.

    Returns:
        0 when every rank succeeded, else the status of the first rank that failed
        (``128 + s`` for a rank killed by signal ``s``).

    Raises:
        ValueError: ``nproc < 1``, or this process is itself a launched rank.

    Examples:
        >>> import io
        >>> buf = io.StringIO()
        >>> launch(["-c", "import os; print(os.environ['RANK'], os.environ['MASTER_ADDR'])"],
        ...        nproc=2, out=buf)
        0
        >>> sorted(buf.getvalue().splitlines())
        ['[rank 0] 0 127.0.0.1', '[rank 1] 1 127.0.0.1']
    """
    if int(nproc) < 1:
        raise ValueError(f"launch: nproc must be >= 1, got {nproc}.")
    if launched_rank():
        raise ValueError(f"launch: this process is already rank {os.environ['RANK']} of a "
                         "launched job; a rank must not launch again.")
    out = sys.stdout if out is None else out
    port = int(master_port) if master_port else free_loopback_port()
    base = {k: v for k, v in (os.environ if env is None else env).items()
            if not k.startswith(("TORCHELASTIC_", "GROUP_", "ROLE_"))}
    lock = threading.Lock()
    procs: list[subprocess.Popen] = []
    pumps: list[threading.Thread] = []

    def forward(signum, _frame):
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} \
        if threading.current_thread() is threading.main_thread() else {}
    try:
        for s in old:
            signal.signal(s, forward)
        for r in range(int(nproc)):
            renv = {**base, "RANK": str(r), "LOCAL_RANK": str(r), "WORLD_SIZE": str(nproc),
                    "LOCAL_WORLD_SIZE": str(nproc), "MASTER_ADDR": LOOPBACK,
                    "MASTER_PORT": str(port), LAUNCHED_ENV: str(nproc),
                    "PYTHONUNBUFFERED": "1"}
            # own session: a Ctrl-C reaches the ranks once, forwarded by this process
            p = subprocess.Popen([sys.executable, *argv], env=renv, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True, errors="replace",
                                 start_new_session=True)
            procs.append(p)
            t = threading.Thread(target=_pump, args=(p.stdout, f"[rank {r}] ", out, lock),
                                 daemon=True)
            t.start()
            pumps.append(t)
        status = 0
        while None in [p.poll() for p in procs]:  # a list: poll every rank, every time
            failed = [p for p in procs if p.returncode not in (None, 0)]
            if failed and status == 0:
                status = _status(failed[0].returncode)
                if kill_on_failure:
                    with lock:
                        out.write(f"[launch] rank {procs.index(failed[0])} exited with status "
                                  f"{status}: stopping the other ranks\n")
                    _stop(procs, grace_s)
                    break
            time.sleep(poll_s)
        if status == 0:
            status = next((_status(p.returncode) for p in procs if p.returncode), 0)
        return status
    finally:
        _stop(procs, grace_s)  # only if something went wrong above: normally all have exited
        for t in pumps:
            t.join(5)
        for s, h in old.items():
            signal.signal(s, h)


def main(args: Sequence[str] | None = None) -> int:
    """``python -m csar_torchrl.experiments.launch --nproc M script.py [args...]``."""
    parser = argparse.ArgumentParser(
        prog="python -m csar_torchrl.experiments.launch",
        description="Run a script as M ranks on 127.0.0.1 (store bound to loopback only).")
    parser.add_argument("--nproc", type=int, required=True, help="number of ranks")
    parser.add_argument("--master-port", type=int, default=None,
                        help="store port on 127.0.0.1 (default: a free one)")
    parser.add_argument("script")
    parser.add_argument("script_args", nargs=argparse.REMAINDER)
    ns = parser.parse_args(args)
    return launch([ns.script, *ns.script_args], nproc=ns.nproc, master_port=ns.master_port)


if __name__ == "__main__":
    sys.exit(main())

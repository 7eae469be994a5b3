"""The process group for consensus: rendezvous, the store's bind address, timeouts, peer errors.

Security: torch.distributed has no authentication and no encryption. Anyone who can reach the
store port or the gloo/NCCL ports can join or read and inject parameters. Everything here binds
to 127.0.0.1 unless you name another address -- except torchrun's own store, which listens on
every interface (:func:`init_consensus_process_group` refuses it for a loopback master address
unless ``allow_exposed_store=True``); across machines use a trusted, private network. Nothing
is unpickled from a peer: ranks exchange tensors only
(:mod:`csar_torchrl.consensus.collectives`), never torch's ``*_object`` collectives.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import socket
import sys
import warnings

import torch
import torch.distributed as dist

__all__ = [
    "ConsensusPeerError",
    "DEFAULT_TIMEOUT_S",
    "init_consensus_process_group",
    "listening_addresses",
]

_KEEP_ALIVE: list = []  # the stores / listening sockets this process created

DEFAULT_TIMEOUT_S = 300.0  # above the slowest real-robot step (a pick, a retry, a reset)


class ConsensusPeerError(RuntimeError):
    """A consensus collective failed: a peer died, hung past the timeout, or is unreachable."""


def _is_loopback(addr: str) -> bool:
    if addr == "localhost":
        return True
    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False


def _loopback_interface() -> str:
    return "lo0" if sys.platform == "darwin" else "lo"


def init_consensus_process_group(
    *,
    rank: int | None = None,
    world_size: int | None = None,
    backend: str | None = None,
    master_addr: str | None = None,
    master_port: int | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    interface: str | None = None,
    allow_exposed_store: bool = False,
) -> dist.Store:
    """Start the default process group for consensus, bound to loopback unless told otherwise.

    Without torchrun, pass ``rank`` and ``world_size`` (or set ``RANK`` / ``WORLD_SIZE``):
    rank 0 opens the TCP store on ``master_addr:master_port`` itself and listens on that
    address only (the socket is bound before the store takes it over).

    Under ``torchrun`` call it with no arguments (``timeout_s``, ``backend`` and ``interface``
    still apply): rank, world size, ``MASTER_ADDR`` and ``MASTER_PORT`` come from the
    environment, and the store is torchrun's own. **torchrun's store listens on every
    interface** whatever ``--master-addr`` / ``--rdzv-endpoint`` / ``--local-addr`` say (torch
    2.14.1 gives its ``TCPStore`` no bind address). When the master address is loopback this
    function reads the listening sockets of ``MASTER_PORT`` (``/proc/net/tcp``,
    ``/proc/net/tcp6``) and raises if one is bound to a wildcard address, naming the fix: launch
    one process per rank without torchrun (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR=127.0.0.1``,
    ``MASTER_PORT`` set by hand), or pass ``allow_exposed_store=True`` on a machine whose
    firewall closes the port.

    Nothing travels between ranks as a pickle: the collectives of this module exchange tensors
    only (see :func:`~csar_torchrl.consensus.collectives.all_gather_bytes`).

    Keyword Args:
        rank (int, optional): this process's rank (default ``$RANK``).
        world_size (int, optional): number of agents M (default ``$WORLD_SIZE``).
        backend (str, optional): ``"gloo"`` (CPU tensors) or ``"nccl"`` (CUDA tensors); default
            ``"nccl"`` if CUDA is available, else ``"gloo"``.
        master_addr (str, optional): address of rank 0's store; default ``$MASTER_ADDR`` or
            ``"127.0.0.1"``. A non-loopback address exposes the unauthenticated store and data
            ports on that network: use only a trusted, private one.
        master_port (int, optional): store port; default ``$MASTER_PORT`` or 29500.
        timeout_s (float): timeout of every collective, seconds (default 300). A dead or hung
            peer makes the others raise within it.
        interface (str, optional): network interface for the data connections
            (``GLOO_SOCKET_IFNAME`` / ``NCCL_SOCKET_IFNAME``); default the loopback interface
            when ``master_addr`` is loopback.
        allow_exposed_store (bool): under torchrun with a loopback master address, accept a
            store that listens on every interface instead of raising. Default ``False``.

    Returns:
        The store the group was built on (under torchrun a per-attempt ``PrefixStore`` over
        torchrun's store): use it for out-of-band coordination, e.g. regrouping survivors.

    Raises:
        RuntimeError: under torchrun, the store of a loopback master address listens on every
            interface (see above).

    Examples:
        >>> # python -c "...; init_consensus_process_group(rank=r, world_size=4)" x 4, or
        >>> # torchrun --nproc-per-node=4 --master-addr=127.0.0.1 train.py   (no arguments)
    """
    if dist.is_initialized():
        raise RuntimeError(
            "a default process group already exists. Fix: call init_consensus_process_group "
            "once per process (or skip it and build DistributedConsensusMixer on your group)."
        )
    if rank is None:
        rank = int(os.environ.get("RANK", "-1"))
    if world_size is None:
        world_size = int(os.environ.get("WORLD_SIZE", "-1"))
    if rank < 0 or world_size < 1 or rank >= world_size:
        raise ValueError(
            f"need 0 <= rank < world_size, got rank={rank}, world_size={world_size}. Fix: run "
            "under torchrun (it sets RANK/WORLD_SIZE) or pass rank= and world_size=."
        )
    if timeout_s <= 0:
        raise ValueError(f"timeout_s must be > 0, got {timeout_s}.")
    if backend is None:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
    addr = master_addr or os.environ.get("MASTER_ADDR") or "127.0.0.1"
    port = int(master_port or os.environ.get("MASTER_PORT") or 29500)
    if interface is None and _is_loopback(addr):
        interface = _loopback_interface()
    if interface is not None:
        os.environ.setdefault("GLOO_SOCKET_IFNAME", interface)
        os.environ.setdefault("NCCL_SOCKET_IFNAME", interface)
    timeout = datetime.timedelta(seconds=timeout_s)
    under_torchrun = "TORCHELASTIC_RUN_ID" in os.environ
    if under_torchrun:
        env_addr, env_port = os.environ.get("MASTER_ADDR"), os.environ.get("MASTER_PORT")
        if (master_addr not in (None, env_addr)) or (
            master_port is not None and str(master_port) != env_port
        ):
            raise ValueError(
                f"under torchrun the store address is torchrun's ({env_addr}:{env_port}), got "
                f"master_addr={master_addr!r}, master_port={master_port!r}. Fix: pass "
                "--master-addr/--master-port (or --rdzv-endpoint) to torchrun instead."
            )
        # torchrun's agent keeps one store across --max-restarts attempts, so a restarted
        # init_process_group("env://") reads the dead attempt's gloo addresses and fails with
        # "connectFullMesh failed ... Connect timeout" (torch 2.14.1, static and c10d
        # rendezvous). A PrefixStore per attempt (TORCHELASTIC_RESTART_COUNT) avoids them.
        if _is_loopback(str(env_addr)) and not allow_exposed_store:
            _refuse_exposed_store(str(env_addr), int(env_port))
        agent_store = os.environ.get("TORCHELASTIC_USE_AGENT_STORE") == str(True)
        store = dist.TCPStore(
            env_addr, int(env_port), world_size, not agent_store and rank == 0, timeout,
            multi_tenant=not agent_store,
        )
        attempt = int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0"))
        store = dist.PrefixStore(f"csar_torchrl/attempt_{attempt}", store)
        dist.init_process_group(
            backend, store=store, rank=rank, world_size=world_size, timeout=timeout
        )
        _KEEP_ALIVE.append(store)
        return store
    if rank == 0:
        # Bind the store's listening socket ourselves so it listens on `addr` only
        # (TCPStore alone would listen on every interface).
        family = socket.AF_INET6 if ":" in addr else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((addr, port))
        except OSError as e:
            sock.close()
            raise RuntimeError(
                f"rank 0 cannot listen on {addr}:{port} ({e}). Fix: pick a free master_port or "
                "stop the process that holds it."
            ) from e
        sock.listen(max(128, world_size))
        store = dist.TCPStore(
            addr, port, world_size, True, timeout, wait_for_workers=False,
            master_listen_fd=sock.fileno(),
        )
        _KEEP_ALIVE.append(sock)  # the store listens on this fd: keep it open
    else:
        try:
            store = dist.TCPStore(addr, port, world_size, False, timeout)
        except Exception as e:  # noqa: BLE001 - re-raised with the fix
            raise ConsensusPeerError(
                f"rank {rank} could not reach the store at {addr}:{port} within {timeout_s:.0f} "
                f"s ({e}). Fix: start rank 0, check master_addr/master_port."
            ) from e
    dist.init_process_group(
        backend, store=store, rank=rank, world_size=world_size, timeout=timeout
    )
    _KEEP_ALIVE.append(store)
    return store


def listening_addresses(port: int) -> list[str] | None:
    """Local addresses of the TCP sockets listening on ``port`` (Linux ``/proc/net/tcp*``).

    ``"0.0.0.0"`` or ``"::"`` means every interface. ``None`` where ``/proc/net`` is absent.

    Examples:
        >>> import socket
        >>> s = socket.socket(); s.bind(("127.0.0.1", 0)); s.listen()
        >>> listening_addresses(s.getsockname()[1])
        ['127.0.0.1']
        >>> s.close()
    """
    out, seen = [], False
    for path, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            lines = open(path).read().splitlines()[1:]  # noqa: SIM115 - procfs, read at once
        except OSError:
            continue
        seen = True
        for line in lines:
            fields = line.split()
            if len(fields) < 4 or fields[3] != "0A":  # 0A = TCP_LISTEN
                continue
            addr_hex, port_hex = fields[1].split(":")
            if int(port_hex, 16) != int(port):
                continue
            raw = bytes.fromhex(addr_hex)
            # procfs prints each 32-bit word in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            out.append(str(ipaddress.IPv6Address(raw) if v6 else ipaddress.IPv4Address(raw)))
    return out if seen else None


def _refuse_exposed_store(addr: str, port: int) -> None:
    bound = listening_addresses(port)
    if bound is None:
        warnings.warn(
            f"cannot check which interfaces torchrun's store on port {port} listens on (no "
            "/proc/net/tcp here); torchrun's TCPStore listens on every interface.", stacklevel=3)
        return
    wild = [a for a in bound if ipaddress.ip_address(a).is_unspecified]
    if wild:
        where = ", ".join(f"[{a}]:{port}" for a in wild)
        raise RuntimeError(
            f"torchrun's store listens on every interface ({where}) although MASTER_ADDR="
            f"{addr} is loopback: anyone who reaches this machine on "
            f"port {port} can join the job or read and inject parameters (torch.distributed "
            "has no authentication). torchrun has no option to bind its store to one address "
            "(--master-addr, --rdzv-endpoint=127.0.0.1:PORT and --local-addr only say where to "
            "connect). Fix: on one machine launch one process per rank without torchrun -- "
            "RANK=r WORLD_SIZE=M MASTER_ADDR=127.0.0.1 MASTER_PORT=P python your_script.py for "
            "r = 0..M-1 (rank 0 then binds the store to 127.0.0.1 only); or, if a firewall "
            "closes the port, accept it with init_consensus_process_group("
            "allow_exposed_store=True) (recipes: dist.allow_exposed_store=true)."
        )

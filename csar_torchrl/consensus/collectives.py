"""Exchanging bytes and JSON between ranks as tensors: no pickle crosses the wire.

``torch.distributed``'s ``*_object`` collectives pickle their payload and unpickle what the
peers send; the functions here exchange ``uint8`` / ``int64`` tensors only. Every one is a
collective: every rank of the group must call it.

What a peer sends is not trusted: an announced length above ``max_bytes``
(:data:`DEFAULT_MAX_MESSAGE_BYTES` unless given; every rank must pass the same) or below 0 is
refused before anything is allocated, and a message that is not UTF-8 JSON (bad bytes, nesting
deeper than the parser's recursion limit, not JSON at all) raises
:class:`~csar_torchrl.consensus.ConsensusPeerError` naming the peer's rank. ``timeout_s`` bounds
the whole exchange (both collectives together), on top of the group's per-collective timeout.
"""

from __future__ import annotations

import datetime
import json
import time
from typing import Any

import torch
import torch.distributed as dist

from .process_group import ConsensusPeerError

__all__ = [
    "DEFAULT_MAX_MESSAGE_BYTES",
    "all_gather_bytes",
    "all_gather_json",
    "broadcast_bytes",
    "broadcast_json",
]

# The largest message csar_torchrl sends is DistributedConsensusMixer's layout check: one
# "name shape dtype" string per mixed tensor, 13 KB for the 22.4 M-parameter suction net (208
# tensors, ~63 bytes each). 16 MiB holds the layout of a network of ~250 000 tensors and the
# run's summaries, while a peer announcing 2**45 bytes is refused instead of allocated.
DEFAULT_MAX_MESSAGE_BYTES = 16 << 20

# all_gather of equal-size flat tensors into one (used by DistributedConsensusMixer.mix);
# torch >= 2.14 names it all_gather_single (all_gather_into_tensor is deprecated there)
all_gather_flat = getattr(dist, "all_gather_single", None) or dist.all_gather_into_tensor


def _collective_device(group=None) -> torch.device:
    if dist.get_backend(group) == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


class _Deadline:
    """The time left of ``timeout_s`` for the collectives of one exchange (``None``: no limit)."""

    def __init__(self, timeout_s: float | None, what: str) -> None:
        if timeout_s is not None and timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}.")
        self.timeout_s, self.what = timeout_s, what
        self.t0 = time.monotonic()

    def run(self, fn, *args, **kwargs) -> None:
        if self.timeout_s is None:
            fn(*args, **kwargs)
            return
        left = self.timeout_s - (time.monotonic() - self.t0)
        try:
            if left <= 0:
                raise TimeoutError("no time left")
            fn(*args, async_op=True, **kwargs).wait(timeout=datetime.timedelta(seconds=left))
        except Exception as e:  # noqa: BLE001 - DistBackendError, RuntimeError("timed out"), ...
            raise ConsensusPeerError(
                f"{self.what} did not complete within timeout_s={self.timeout_s:g} s "
                f"(after {time.monotonic() - self.t0:.1f} s): a peer process died, hung or is "
                "unreachable. The process group is unusable now: restart the job from the last "
                f"checkpoints. Cause: {type(e).__name__}: {(str(e).splitlines() or [''])[0]}"
            ) from e


def _check_max_bytes(max_bytes: int) -> int:
    if not isinstance(max_bytes, int) or max_bytes < 0:
        raise ValueError(f"max_bytes must be an int >= 0, got {max_bytes!r}.")
    return max_bytes


def _check_length(n: int, *, peer: int, me: int, max_bytes: int, what: str) -> None:
    """Raises unless a length announced by ``peer`` lies in ``[0, max_bytes]``."""
    if 0 <= n <= max_bytes:
        return
    if peer == me:
        raise ValueError(
            f"rank {me}: this rank's {what} message is {n} bytes, above max_bytes={max_bytes}; "
            "the peers refuse it too. Fix: send less, or pass a larger max_bytes on every rank.")
    raise ConsensusPeerError(
        f"rank {me}: rank {peer} announced {n} bytes for its {what} message, outside [0, "
        f"max_bytes={max_bytes}]; refused before allocating them. A peer running another version "
        "of csar_torchrl, or a process that is not one of the job's ranks (torch.distributed has "
        "no authentication), sent it. Fix: run the same code on every rank, on a trusted "
        "network; raise max_bytes on every rank if the messages really are that large.")


def _to_bytes(t: torch.Tensor) -> bytes:
    return t.cpu().numpy().tobytes()


def all_gather_bytes(data: bytes, *, group=None, max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                     timeout_s: float | None = None) -> list[bytes]:
    """Every rank's ``data``, exchanged as ``uint8`` / ``int64`` tensors (no pickle).

    ``torch.distributed``'s ``*_object`` collectives pickle their payload and unpickle what the
    peers send: a peer (or anyone who reached the unauthenticated ports) could run code in this
    process. This exchanges raw bytes: first every length (``int64``), then the padded bytes
    (``uint8``). A collective: every rank of ``group`` must call it, with the same ``max_bytes``.

    Keyword Args:
        group (ProcessGroup, optional): default the default group.
        max_bytes (int): the longest message accepted from any rank (default
            :data:`DEFAULT_MAX_MESSAGE_BYTES`, 16 MiB); checked on the announced lengths, before
            the receive buffer is allocated.
        timeout_s (float, optional): deadline of the whole exchange (both collectives), seconds;
            default: only the group's per-collective timeout.

    Raises:
        ConsensusPeerError: a peer announced a length outside ``[0, max_bytes]`` (naming its
            rank), or the exchange failed or missed ``timeout_s``.
        ValueError: this rank's own ``data`` is longer than ``max_bytes`` (raised after the
            lengths are exchanged, so no peer is left waiting).

    Examples:
        >>> # on every rank: hosts = [b.decode() for b in all_gather_bytes(name.encode())]
    """
    max_bytes = _check_max_bytes(max_bytes)
    dev = _collective_device(group)
    world = dist.get_world_size(group)
    me = dist.get_rank(group)
    deadline = _Deadline(timeout_s, f"rank {me}: all_gather_bytes")
    n = torch.tensor([len(data)], dtype=torch.int64, device=dev)
    sizes = [torch.empty_like(n) for _ in range(world)]
    deadline.run(dist.all_gather, sizes, n, group=group)
    lengths = [int(x.item()) for x in sizes]
    for peer, k in enumerate(lengths):
        _check_length(k, peer=peer, me=me, max_bytes=max_bytes, what="all_gather_bytes")
    buf = torch.zeros(max(1, *lengths), dtype=torch.uint8)
    if data:
        buf[: len(data)] = torch.frombuffer(bytearray(data), dtype=torch.uint8)
    buf = buf.to(dev)
    out = [torch.empty_like(buf) for _ in range(world)]
    deadline.run(dist.all_gather, out, buf, group=group)
    return [_to_bytes(o[:k]) for o, k in zip(out, lengths, strict=True)]


def broadcast_bytes(data: bytes | None, *, src: int = 0, group=None,
                    max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                    timeout_s: float | None = None) -> bytes:
    """Rank ``src``'s ``data`` on every rank (as ``int64`` length + ``uint8`` tensors; no pickle).

    ``data`` is ignored on the other ranks (pass ``None``). ``src`` is a rank of ``group``.
    ``max_bytes`` and ``timeout_s`` as in :func:`all_gather_bytes` (the announced length is
    checked before the buffer is allocated).

    Raises:
        ConsensusPeerError: ``src`` announced a length outside ``[0, max_bytes]``, or the
            exchange failed or missed ``timeout_s``.
        ValueError: on ``src``, its ``data`` is longer than ``max_bytes``.
    """
    max_bytes = _check_max_bytes(max_bytes)
    dev = _collective_device(group)
    me = dist.get_rank(group)
    deadline = _Deadline(timeout_s, f"rank {me}: broadcast_bytes from rank {src}")
    n = torch.tensor([len(data) if me == src and data else 0], dtype=torch.int64, device=dev)
    deadline.run(dist.broadcast, n, group_src=src, group=group)
    length = int(n.item())
    _check_length(length, peer=src, me=me, max_bytes=max_bytes, what="broadcast_bytes")
    buf = torch.zeros(max(1, length), dtype=torch.uint8)
    if me == src and data:
        buf[: len(data)] = torch.frombuffer(bytearray(data), dtype=torch.uint8)
    buf = buf.to(dev)
    deadline.run(dist.broadcast, buf, group_src=src, group=group)
    return _to_bytes(buf[:length])


def _parse_json(raw: bytes, *, peer: int, me: int) -> Any:
    """``raw`` from rank ``peer`` as JSON; anything that does not parse is the peer's fault."""
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:  # JSONDecodeError: ValueError
        raise ConsensusPeerError(
            f"rank {me}: the message from rank {peer} ({len(raw)} bytes) is not UTF-8 JSON: "
            f"{type(e).__name__}: {str(e)[:200]}. A peer running another version of "
            "csar_torchrl, or a process that is not one of the job's ranks (torch.distributed "
            "has no authentication), sent it. Fix: run the same code on every rank, on a "
            "trusted network.") from None


def all_gather_json(obj: Any, *, group=None, max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                    timeout_s: float | None = None) -> list[Any]:
    """Every rank's JSON-serialisable ``obj`` (``json`` over :func:`all_gather_bytes`).

    Raises:
        ConsensusPeerError: as :func:`all_gather_bytes`, or a peer's message is not UTF-8 JSON
            (bad bytes, too deep, not JSON); the message names the peer's rank.
    """
    me = dist.get_rank(group)
    raws = all_gather_bytes(json.dumps(obj).encode(), group=group, max_bytes=max_bytes,
                            timeout_s=timeout_s)
    return [_parse_json(b, peer=r, me=me) for r, b in enumerate(raws)]


def broadcast_json(obj: Any, *, src: int = 0, group=None,
                   max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
                   timeout_s: float | None = None) -> Any:
    """Rank ``src``'s JSON-serialisable ``obj`` on every rank (over :func:`broadcast_bytes`).

    Raises:
        ConsensusPeerError: as :func:`broadcast_bytes`, or ``src``'s message is not UTF-8 JSON.
    """
    me = dist.get_rank(group)
    raw = broadcast_bytes(json.dumps(obj).encode() if me == src else None, src=src, group=group,
                          max_bytes=max_bytes, timeout_s=timeout_s)
    return _parse_json(raw, peer=src, me=me)

"""Exchanging bytes and JSON between ranks as tensors: no pickle crosses the wire.

``torch.distributed``'s ``*_object`` collectives pickle their payload and unpickle what the
peers send; the functions here exchange ``uint8`` / ``int64`` tensors only. Every one is a
collective: every rank of the group must call it.
"""

from __future__ import annotations

import json
from typing import Any

import torch
import torch.distributed as dist

__all__ = ["all_gather_bytes", "all_gather_json", "broadcast_bytes", "broadcast_json"]

# all_gather of equal-size flat tensors into one (used by DistributedConsensusMixer.mix);
# torch >= 2.14 names it all_gather_single (all_gather_into_tensor is deprecated there)
all_gather_flat = getattr(dist, "all_gather_single", None) or dist.all_gather_into_tensor


def _collective_device(group=None) -> torch.device:
    if dist.get_backend(group) == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def all_gather_bytes(data: bytes, *, group=None) -> list[bytes]:
    """Every rank's ``data``, exchanged as ``uint8`` / ``int64`` tensors (no pickle).

    ``torch.distributed``'s ``*_object`` collectives pickle their payload and unpickle what the
    peers send: a peer (or anyone who reached the unauthenticated ports) could run code in this
    process. This exchanges raw bytes: first every length (``int64``), then the padded bytes
    (``uint8``). A collective: every rank of ``group`` must call it.

    Examples:
        >>> # on every rank: hosts = [b.decode() for b in all_gather_bytes(name.encode())]
    """
    dev = _collective_device(group)
    world = dist.get_world_size(group)
    n = torch.tensor([len(data)], dtype=torch.int64, device=dev)
    sizes = [torch.empty_like(n) for _ in range(world)]
    dist.all_gather(sizes, n, group=group)
    lengths = [int(x.item()) for x in sizes]
    buf = torch.zeros(max(1, *lengths), dtype=torch.uint8)
    if data:
        buf[: len(data)] = torch.frombuffer(bytearray(data), dtype=torch.uint8)
    buf = buf.to(dev)
    out = [torch.empty_like(buf) for _ in range(world)]
    dist.all_gather(out, buf, group=group)
    return [o[:k].cpu().numpy().tobytes() for o, k in zip(out, lengths, strict=True)]


def broadcast_bytes(data: bytes | None, *, src: int = 0, group=None) -> bytes:
    """Rank ``src``'s ``data`` on every rank (as ``int64`` length + ``uint8`` tensors; no pickle).

    ``data`` is ignored on the other ranks (pass ``None``). ``src`` is a rank of ``group``.
    """
    dev = _collective_device(group)
    me = dist.get_rank(group)
    n = torch.tensor([len(data) if me == src else 0], dtype=torch.int64, device=dev)
    dist.broadcast(n, group_src=src, group=group)
    buf = torch.zeros(max(1, int(n.item())), dtype=torch.uint8)
    if me == src and data:
        buf[: len(data)] = torch.frombuffer(bytearray(data), dtype=torch.uint8)
    buf = buf.to(dev)
    dist.broadcast(buf, group_src=src, group=group)
    return buf[: int(n.item())].cpu().numpy().tobytes()


def all_gather_json(obj: Any, *, group=None) -> list[Any]:
    """Every rank's JSON-serialisable ``obj`` (``json`` over :func:`all_gather_bytes`)."""
    return [json.loads(b.decode()) for b in all_gather_bytes(json.dumps(obj).encode(),
                                                            group=group)]


def broadcast_json(obj: Any, *, src: int = 0, group=None) -> Any:
    """Rank ``src``'s JSON-serialisable ``obj`` on every rank (over :func:`broadcast_bytes`)."""
    me = dist.get_rank(group)
    raw = broadcast_bytes(json.dumps(obj).encode() if me == src else None, src=src, group=group)
    return json.loads(raw.decode())

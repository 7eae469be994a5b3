"""Worker for tests/consensus/test_peer_messages.py (3 spawned gloo ranks on 127.0.0.1).

Rank 1 plays a bad peer at the collective boundary (raw ``torch.distributed`` calls announcing
lengths or sending bytes no csar_torchrl rank would); ranks 0 and 2 call the library's
collectives and record what they get. Then rank 2's agent holds a NaN (a mix must refuse on
every rank, changing nothing), and then rank 2 skips its own finiteness check (the others must
refuse its chunk). Each case is a collective every rank takes part in, so the ranks stay in step;
the results go to ``rank<r>.json``.
"""

import json
import os
import time

import torch
import torch.distributed as dist
from torch import nn

BAD = 1  # the peer that sends what a csar_torchrl rank never would
WORLD = 3


def make_net(rank: int) -> nn.Module:
    torch.manual_seed(10 + rank)
    return nn.Sequential(nn.Linear(4, 6), nn.BatchNorm1d(6), nn.Linear(6, 3))


def _bits(net: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone().reshape(-1).view(torch.uint8)
            for k, v in net.state_dict().items()}


def _same(a, b) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def _bad_length(n: int, *, broadcast: bool = False) -> None:
    t = torch.tensor([n], dtype=torch.int64)
    if broadcast:
        dist.broadcast(t, src=BAD)
    else:
        dist.all_gather([torch.empty_like(t) for _ in range(WORLD)], t)


def _cases(rank: int):
    from csar_torchrl.consensus import (
        all_gather_bytes,
        all_gather_json,
        broadcast_bytes,
        broadcast_json,
    )

    bad = rank == BAD
    yield "huge_length", (lambda: _bad_length(2**45)) if bad else (
        lambda: all_gather_bytes(b"hello"))
    yield "negative_length", (lambda: _bad_length(-5)) if bad else (
        lambda: all_gather_bytes(b"hello"))
    for name, raw in (("bad_utf8", b"\xff\xfe{}"), ("deep_json", b"[" * 100_000),
                      ("not_json", b"hello, not json")):
        yield name, (lambda raw=raw: all_gather_bytes(raw)) if bad else (
            lambda: all_gather_json({"a": [1, 2]}))
    yield "broadcast_huge_length", (lambda: _bad_length(2**45, broadcast=True)) if bad else (
        lambda: broadcast_bytes(None, src=BAD))
    yield "broadcast_not_json", (lambda: broadcast_bytes(b"\xff" * 3, src=BAD)) if bad else (
        lambda: broadcast_json(None, src=BAD))


def worker(rank: int, port: int, out_dir: str) -> None:
    torch.set_num_threads(1)
    from csar_torchrl.consensus import (
        ConsensusPeerError,
        DistributedConsensusMixer,
        Topology,
        all_gather_bytes,
        init_consensus_process_group,
    )
    from csar_torchrl.consensus import distributed as dist_mod

    init_consensus_process_group(rank=rank, world_size=WORLD, master_port=port, timeout_s=20)
    results: dict = {}

    def record(name, fn, **extra):
        t0 = time.monotonic()
        try:
            fn()
            out = {"type": None}
        except Exception as e:  # noqa: BLE001 - what the case raised is the result
            out = {"type": type(e).__name__, "error": str(e)}
        results[name] = {**out, "elapsed": time.monotonic() - t0, **extra}
        save()

    def save():  # after every case: what ran is kept even if a later case hangs
        with open(os.path.join(out_dir, f"rank{rank}.json"), "w") as f:
            json.dump(results, f)

    for name, fn in _cases(rank):
        record(name, fn)
        dist.barrier()

    # rank 2's agent holds a NaN in its last tensor (the last chunk): the mix is refused on
    # every rank before any chunk is written; rank 2 restores its agent and the next mix runs
    net = make_net(rank)
    mixer = DistributedConsensusMixer(net, Topology.line(WORLD), chunk_numel=16,
                                      agent_names=["sim0", "sim1", "real"])
    saved = {k: v.clone() for k, v in net.state_dict().items()}
    if rank == 2:
        with torch.no_grad():
            net[2].bias[1] = float("nan")
    before = _bits(net)
    record("nan_agent", mixer.mix)
    results["nan_agent"]["untouched"] = _same(before, _bits(net))
    results["nan_agent"]["num_mixes"] = mixer.num_mixes
    net.load_state_dict(saved)  # in place: the checkpoint restore the error asks for
    record("after_restore", mixer.mix)
    results["after_restore"]["finite"] = all(
        bool(torch.isfinite(v).all()) for v in net.state_dict().values())
    results["after_restore"]["changed"] = not _same(_bits(make_net(rank)), _bits(net))

    # rank 2 skips its own check and sends a NaN in the first chunk: every rank refuses it
    liar = DistributedConsensusMixer(make_net(rank), Topology.line(WORLD), chunk_numel=16,
                                     timeout_s=5)
    if rank == 2:
        dist_mod.find_nonfinite = lambda *a, **k: {}
        with torch.no_grad():
            liar.module[0].weight[0, 0] = float("nan")
    before = _bits(liar.module)
    record("lying_peer", liar.mix)
    results["lying_peer"]["untouched"] = _same(before, _bits(liar.module))

    # a deadline for the whole exchange: rank 2 never joins, ranks 0 and 1 give up in 1 s
    if rank != 2:
        record("deadline", lambda: all_gather_bytes(b"x", timeout_s=1.0))
    results["peer_error_type"] = ConsensusPeerError.__name__
    results["done"] = True
    save()
    if rank == 2:
        time.sleep(3)  # let the others time out waiting for this rank
    os._exit(0)  # the group is broken by the deadline case; skip the atexit teardown

"""Worker functions for tests/consensus/test_distributed.py (run in spawned processes)."""

import json
import os
import signal
import time

import torch
from torch import nn


class TinyNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(5, 7)
        self.bn = nn.BatchNorm1d(7)
        self.fc2 = nn.Linear(7, 2)

    def forward(self, x):
        return self.fc2(torch.relu(self.bn(self.fc1(x))))


def make_net(rank: int) -> TinyNet:
    torch.manual_seed(100 + rank)
    return TinyNet()


def batch(rank: int, step: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(1000 * rank + step)
    return torch.randn(6, 5, generator=g)


def loss_fn(net: nn.Module, rank: int, step: int) -> torch.Tensor:
    return (net(batch(rank, step)) - 1.0).pow(2).mean()


def schedule():
    """(order, steps) phases run by both the distributed and the reference training."""
    return [("cta", 3), ("atc", 3)]


def worker(rank: int, world: int, port: int, out_dir: str, mode: str, timeout: float) -> None:
    """Phase 1: CTA then ATC training with the distributed mixer; save the state dict.

    Phase 2: keep mixing on a group with ``timeout``; after 3 mixes the last rank is SIGKILLed
    (``mode="killed"``) or stops mixing while staying alive (``mode="hung"``); the others record
    the error they get and how long the failing mix took.
    """
    torch.set_num_threads(1)
    from csar_torchrl.consensus import (
        ConsensusHook,
        ConsensusPeerError,
        DistributedConsensusMixer,
        Topology,
        init_consensus_process_group,
    )

    init_consensus_process_group(rank=rank, world_size=world, master_port=port, timeout_s=60)
    net = make_net(rank)
    opt = torch.optim.SGD(net.parameters(), lr=0.05, momentum=0.9)
    mixer = DistributedConsensusMixer(net, Topology.ring(world), chunk_numel=16)  # 5 chunks
    step = 0
    for order, n in schedule():
        hook = ConsensusHook(mixer, order=order)
        hook.register_optimizer(opt)
        for _ in range(n):
            opt.zero_grad()
            loss_fn(net, rank, step).backward()
            opt.step()  # the hook mixes before (CTA) or after (ATC)
            step += 1
        hook.remove()
    torch.save(net.state_dict(), os.path.join(out_dir, f"rank{rank}.pt"))

    faulty = DistributedConsensusMixer(make_net(rank), Topology.ring(world), timeout_s=timeout)
    result = {"rank": rank, "mixes": 0}
    for i in range(200):
        if rank == world - 1 and i == 3:
            if mode == "killed":
                os.kill(os.getpid(), signal.SIGKILL)
            else:  # hung: alive, holding its sockets, never mixing again
                time.sleep(300)
        t0 = time.monotonic()
        try:
            faulty.mix()
        except ConsensusPeerError as e:
            result.update(error=str(e), elapsed=time.monotonic() - t0, type=type(e).__name__)
            break
        result["mixes"] += 1
        time.sleep(0.02)
    with open(os.path.join(out_dir, f"rank{rank}.json"), "w") as f:
        json.dump(result, f)
    os._exit(0)  # the group is broken; skip the atexit teardown

"""Distributed consensus mixing latency over loopback (issue 7).

M = 4 processes on 127.0.0.1 (gloo), each holding one suction-net-sized agent (2 x ResNet-18
trunk + BN + 1x1 head, 22.4 M parameters). Measures ``DistributedConsensusMixer.mix()`` (one
all_gather of each rank's flat buffer + its row of W, ring topology) per call, as seen by
rank 0 after a barrier, against the single-process ``ConsensusMixer.mix()`` over the same 4
agents in one process on the same machine.

Run: ``python benchmarks/bench_distributed.py`` (about 1-2 minutes on 2 cores); writes
``benchmarks/results/bench_distributed.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.multiprocessing as mp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_consensus import SuctionNetSized, machine  # noqa: E402

from csar_torchrl.consensus import (  # noqa: E402
    ConsensusMixer,
    DistributedConsensusMixer,
    Topology,
    init_consensus_process_group,
)

RESULTS = Path(__file__).resolve().parent / "results" / "bench_distributed.json"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def worker(rank: int, world: int, port: int, reps: int, out: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    init_consensus_process_group(rank=rank, world_size=world, master_port=port, timeout_s=600)
    torch.manual_seed(rank)
    net = SuctionNetSized()
    mixer = DistributedConsensusMixer(net, Topology.ring(world))
    times = []
    for i in range(reps + 1):
        dist.barrier()
        t0 = time.perf_counter()
        mixer.mix()
        if i:  # first call is a warm-up
            times.append(time.perf_counter() - t0)
    dist.barrier()
    if rank == 0:
        Path(out).write_text(json.dumps({"times": times, "numel": mixer.numel_per_agent}))
    dist.destroy_process_group()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", type=int, default=4)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    info = machine()
    print(info, flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        res_file = str(Path(tmp) / "rank0.json")
        t0 = time.perf_counter()
        mp.start_processes(
            worker,
            args=(args.world, free_port(), args.reps, res_file),
            nprocs=args.world,
            start_method="spawn",
        )
        wall = time.perf_counter() - t0
        dist_res = json.loads(Path(res_file).read_text())
    d = dist_res["times"]
    print(f"distributed mix (M={args.world}, gloo, loopback): median {statistics.median(d):.3f} s"
          f" {d}", flush=True)

    base = SuctionNetSized()
    nets = [copy.deepcopy(base) for _ in range(args.world)]
    mixer = ConsensusMixer(nets, Topology.ring(args.world))
    mixer.mix()
    s = []
    for _ in range(args.reps):
        t1 = time.perf_counter()
        mixer.mix()
        s.append(time.perf_counter() - t1)
    print(f"single-process mix (M={args.world}): median {statistics.median(s):.3f} s {s}")
    nbytes = dist_res["numel"] * 4
    result = {
        "benchmark": "bench_distributed",
        "command": "python benchmarks/bench_distributed.py",
        "machine": info,
        "num_agents": args.world,
        "topology": "ring (Metropolis)",
        "backend": "gloo over 127.0.0.1",
        "numel_per_agent": dist_res["numel"],
        "bytes_per_agent": nbytes,
        "distributed_mix_s": statistics.median(d),
        "single_process_mix_s": statistics.median(s),
        "slowdown_vs_single_process": statistics.median(d) / statistics.median(s),
        "distributed_all_gather_GBps_per_rank_received": (args.world - 1) * nbytes
        / statistics.median(d) / 1e9,
        "note": "all M ranks share this machine's cores with each other (and other users); the "
        "distributed time is rank 0's, each call after a barrier; the first call is a warm-up",
        "wall_time_of_distributed_run_s": wall,
        "raw": {"distributed": d, "single_process": s},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

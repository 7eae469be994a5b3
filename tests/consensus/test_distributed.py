"""DistributedConsensusMixer with 4 real gloo processes on 127.0.0.1."""

import json
import time

import pytest
import torch
import torch.multiprocessing as mp

from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, Topology
from tests._launch import free_port
from tests.consensus import _dist_workers as w

WORLD = 4
TIMEOUT = 4.0


def run_workers(args, deadline_s: float):
    """Start WORLD spawned workers; wait for ranks 0..WORLD-2, then kill what is left."""
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=w.worker, args=(r, *args)) for r in range(WORLD)]
    for p in procs:
        p.start()
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and any(p.is_alive() for p in procs[:-1]):
        if any(p.exitcode not in (None, 0) for p in procs[:-1]):
            break
        time.sleep(0.1)
    for p in procs:  # only our own children, by pid
        if p.is_alive():
            p.kill()
        p.join(5)
    return procs


def reference_training():
    """The same runs with the single-process mixer: M nets, M optimizers, one hook per phase."""
    torch.set_num_threads(1)
    nets = [w.make_net(r) for r in range(WORLD)]
    opts = [torch.optim.SGD(n.parameters(), lr=0.05, momentum=0.9) for n in nets]
    mixer = ConsensusMixer(nets, Topology.ring(WORLD))
    step = 0
    for order, n in w.schedule():
        hook = ConsensusHook(mixer, order=order)
        hook.register_optimizer(*opts)
        for _ in range(n):
            for r, (net, opt) in enumerate(zip(nets, opts, strict=True)):
                opt.zero_grad()
                w.loss_fn(net, r, step).backward()
            for opt in opts:
                opt.step()
            step += 1
        hook.remove()
    return [n.state_dict() for n in nets], mixer


@pytest.mark.xdist_group("distributed")  # 4 ranks: one distributed test at a time under xdist
@pytest.mark.parametrize("mode", ["killed", "hung"])
def test_four_gloo_processes(tmp_path, mode):
    # generous deadline: 4 spawned processes import torch on a shared 2-core machine
    procs = run_workers((WORLD, free_port(), str(tmp_path), mode, TIMEOUT), deadline_s=300)
    codes = [p.exitcode for p in procs]
    assert codes[:-1] == [0] * (WORLD - 1), codes

    # 1) CTA then ATC steps: the same parameters as the single-process mixer
    ref, mixer = reference_training()
    assert mixer.num_mixes == sum(n for _, n in w.schedule())
    for r in range(WORLD):
        got = torch.load(tmp_path / f"rank{r}.pt", weights_only=True)
        for key, value in ref[r].items():
            if value.is_floating_point():
                torch.testing.assert_close(got[key], value, rtol=1e-6, atol=1e-6)
            else:
                assert torch.equal(got[key], value), key  # num_batches_tracked: never mixed
    init = [w.make_net(r).state_dict()["fc1.weight"] for r in range(2)]
    final = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True)["fc1.weight"]
             for r in range(2)]
    assert (final[0] - final[1]).norm() < 0.2 * (init[0] - init[1]).norm()

    # 2) the last rank was killed / hung: the others fail clearly within the timeout
    for r in range(WORLD - 1):
        res = json.loads((tmp_path / f"rank{r}.json").read_text())
        assert res["type"] == "ConsensusPeerError", res
        assert res["mixes"] == 3, res  # everyone mixed three times, then the peer vanished
        assert res["elapsed"] <= TIMEOUT + 2.0, res
        assert f"rank {r}/{WORLD}" in res["error"] and "peer process died, hung" in res["error"]
        assert "restart" in res["error"] and f"timeout {TIMEOUT:g} s" in res["error"]


def test_validation_without_process_group():
    from torch import nn

    from csar_torchrl.consensus import DistributedConsensusMixer, init_consensus_process_group

    with pytest.raises(ValueError, match="not initialised"):
        DistributedConsensusMixer(nn.Linear(2, 2), Topology.ring(4))
    with pytest.raises(ValueError, match="rank < world_size"):
        init_consensus_process_group(rank=4, world_size=4)

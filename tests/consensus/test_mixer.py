import copy

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss

from csar_torchrl.consensus import ConsensusMixer, Topology, consensus_step


class SmallNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(2, 3, 3)
        self.bn = nn.BatchNorm2d(3)
        self.head = nn.Linear(3, 2)
        self.register_buffer("scale64", torch.ones(2, dtype=torch.float64))

    def forward(self, x):
        y = torch.relu(self.bn(self.conv(x))).mean((-1, -2))
        return self.head(y) * self.scale64.float()


def random_connected(m: int, gen: torch.Generator) -> Topology:
    """A random spanning tree plus random extra edges, Metropolis weights."""
    g = torch.zeros(m, m)
    for i in range(1, m):
        j = int(torch.randint(0, i, (1,), generator=gen))
        g[i, j] = g[j, i] = 1
    extra = (torch.rand(m, m, generator=gen) < 0.3).float()
    g = ((g + extra + extra.T) > 0).float()
    g.fill_diagonal_(0)
    return Topology.from_graph(g)


def make_agents(m: int, seed: int = 0):
    torch.manual_seed(seed)
    nets = [SmallNet() for _ in range(m)]
    with torch.no_grad():
        for net in nets:
            net.bn.running_mean.normal_()
            net.bn.running_var.uniform_(0.5, 2.0)
            net.bn.num_batches_tracked.fill_(int(torch.randint(0, 100, ())))
            net.scale64.normal_()
    return nets


def snapshot(nets):
    return [{k: v.detach().clone() for k, v in n.state_dict().items()} for n in nets]


@pytest.mark.parametrize("m", [1, 2, 3, 5, 8])
def test_mix_equals_reference_einsum(m):
    gen = torch.Generator().manual_seed(m)
    topo = random_connected(m, gen)
    nets = make_agents(m, seed=m)
    before = snapshot(nets)
    mixer = ConsensusMixer(nets, topo, block_bytes=256)  # small blocks: exercise the blocking
    mixer.mix()
    w = topo.mixing_matrix
    after = snapshot(nets)
    for key in before[0]:
        stacked = torch.stack([b[key] for b in before])
        got = torch.stack([a[key] for a in after])
        if not stacked.is_floating_point():
            assert torch.equal(got, stacked), key  # num_batches_tracked untouched
            continue
        ref = torch.einsum("mk,k...->m...", w.to(stacked.dtype), stacked)
        torch.testing.assert_close(got, ref, rtol=1e-6, atol=1e-6)
    if m == 1:
        for key in before[0]:
            assert torch.equal(before[0][key], after[0][key])


def test_repeated_mixing_converges_within_rate():
    m = 6
    topo = Topology.ring(m)
    rho = topo.convergence_factor
    nets = make_agents(m)
    mean = [p.detach().double().clone() for p in
            (torch.stack(ps).mean(0) for ps in zip(*[list(n.parameters()) for n in nets],
                                                  strict=True))]
    mixer = ConsensusMixer(nets, topo, include_buffers=False)
    d0 = mixer.disagreement()
    for k in range(1, 31):
        mixer.mix()
        assert mixer.disagreement() <= rho**k * d0 * (1 + 1e-5) + 1e-6
    for p, mu in zip(nets[3].parameters(), mean, strict=True):
        torch.testing.assert_close(p.double(), mu, atol=1e-5, rtol=0)


def test_steps_applies_w_k_times():
    topo = Topology.line(4)
    a, b = make_agents(4, seed=1), make_agents(4, seed=1)
    ConsensusMixer(a, topo, steps=3).mix()
    mb = ConsensusMixer(b, topo)
    for _ in range(3):
        mb.mix()
    for na, nb in zip(a, b, strict=True):
        for pa, pb in zip(na.state_dict().values(), nb.state_dict().values(), strict=True):
            torch.testing.assert_close(pa, pb, rtol=1e-6, atol=1e-6)


def test_buffers_optional_and_grads_untouched():
    nets = make_agents(3)
    out = sum(n(torch.randn(2, 2, 5, 5)).sum() for n in nets)  # train mode: updates BN stats
    out.backward()
    before = snapshot(nets)
    grads = [[p.grad.clone() for p in n.parameters()] for n in nets]
    mixer = ConsensusMixer(nets, Topology.complete(3), include_buffers=False)
    mixer.mix()
    after = snapshot(nets)
    for b, a in zip(before, after, strict=True):
        assert torch.equal(b["bn.running_mean"], a["bn.running_mean"])
        assert torch.equal(b["scale64"], a["scale64"])
        assert not torch.equal(b["conv.weight"], a["conv.weight"])
    torch.testing.assert_close(after[0]["conv.weight"], after[2]["conv.weight"])
    for n, g in zip(nets, grads, strict=True):
        for p, g0 in zip(n.parameters(), g, strict=True):
            assert torch.equal(p.grad, g0)
    assert all(not n.startswith("buffer:") for n in mixer.mixed_names)


def test_float64_buffer_mixed_in_own_group():
    nets = make_agents(2)
    s = [n.scale64.clone() for n in nets]
    mixer = ConsensusMixer(nets, Topology.complete(2))
    mixer.mix()
    torch.testing.assert_close(nets[0].scale64, (s[0] + s[1]) / 2)
    assert nets[0].scale64.dtype == torch.float64


def test_identity_optimizer_and_dqnloss_built_before_mixer():
    torch.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2)) for _ in range(3)]
    actors = [QValueActor(n, in_keys=["observation"], action_space="categorical") for n in nets]
    losses = [DQNLoss(a, delay_value=True, action_space="categorical") for a in actors]
    opts = [torch.optim.Adam(n.parameters(), lr=1e-2) for n in nets]
    # one Adam step before the mixer so the optimizer has state
    for n, o in zip(nets, opts, strict=True):
        n(torch.randn(5, 4)).sum().backward()
        o.step()
    state_before = [copy.deepcopy(o.state_dict()["state"]) for o in opts]
    param_ids = [[id(p) for p in n.parameters()] for n in nets]
    mixer = ConsensusMixer(nets, Topology.complete(3))
    assert [[id(p) for p in n.parameters()] for n in nets] == param_ids
    mixer.mix()
    w0 = nets[0][0].weight.detach().clone()
    torch.testing.assert_close(nets[1][0].weight, w0)
    # optimizer state untouched by the mix
    for o, sb in zip(opts, state_before, strict=True):
        for k, st in o.state_dict()["state"].items():
            for name, v in st.items():
                assert torch.equal(torch.as_tensor(v), torch.as_tensor(sb[k][name]))
    # DQNLoss sees the mixed values through the same Parameter objects
    lp = losses[1].value_network_params
    assert any(v is nets[1][0].weight for v in lp.values(True, True))
    td = TensorDict(
        {
            "observation": torch.randn(6, 4),
            "action": torch.randint(0, 2, (6,)),
            ("next", "observation"): torch.randn(6, 4),
            ("next", "reward"): torch.randn(6, 1),
            ("next", "done"): torch.zeros(6, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(6, 1, dtype=torch.bool),
        },
        batch_size=[6],
    )
    l0 = losses[0](td)["loss"]
    l1 = losses[1](td)["loss"]  # the same online params after mixing -> same TD error inputs
    assert torch.isfinite(l0) and torch.isfinite(l1)
    # stepping an optimizer built before the mixer changes the tensors the next mix reads
    opts[1].zero_grad()
    losses[1](td)["loss"].backward()
    opts[1].step()
    stepped = [n[0].weight.detach().clone() for n in nets]
    assert not torch.equal(stepped[1], w0)
    mixer.mix()
    torch.testing.assert_close(nets[0][0].weight, sum(stepped) / 3)


def _bn_dqn_agents(m=2):
    """M nets with BatchNorm (running means 0, 1, ...) and stock DQNLosses built BEFORE a mixer."""
    torch.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(4, 8), nn.BatchNorm1d(8), nn.ReLU(), nn.Linear(8, 2))
            for _ in range(m)]
    with torch.no_grad():
        for k, n in enumerate(nets):
            n[1].running_mean.fill_(float(k))
    losses = [DQNLoss(QValueActor(n, in_keys=["observation"], action_space="categorical"),
                      delay_value=True, action_space="categorical") for n in nets]
    return nets, losses


def _loss_running_mean(loss):
    return loss.value_network_params["module", "0", "module", "1", "running_mean"]


def test_stock_dqnloss_built_before_mixer_reads_mixed_batchnorm_statistics():
    nets, losses = _bn_dqn_agents()
    mixer = ConsensusMixer(nets, Topology.complete(2))  # no set-up step, no registration
    mixer.mix()
    for net, loss in zip(nets, losses, strict=True):
        torch.testing.assert_close(net[1].running_mean, torch.full((8,), 0.5))
        torch.testing.assert_close(_loss_running_mean(loss), torch.full((8,), 0.5))
    # what the loss computes in eval mode (running statistics) is the mixed net's output
    x = torch.randn(5, 4)
    nets[0].eval()
    with losses[0].value_network_params.to_module(losses[0].value_network):
        q_loss = losses[0].value_network(TensorDict({"observation": x}, [5]))["action_value"]
    torch.testing.assert_close(q_loss, nets[0](x))
    # the target copy is the loss's own (delayed) copy: untouched by the mix, by design
    target = losses[1].target_value_network_params["module", "0", "module", "1", "running_mean"]
    assert torch.equal(target, torch.ones(8))
    mixer.verify(losses)


def test_verify_detects_a_loss_that_reads_a_diverged_copy():
    nets, losses = _bn_dqn_agents()
    mixer = ConsensusMixer(nets, Topology.complete(2), loss_modules=losses)
    mixer.verify()
    mixer.mix()
    mixer.verify()
    # replacing the net's buffer (what module.to(other_device) does to buffers) leaves the
    # loss with its own copy: the next mix reaches the net but not the loss
    nets[1][1].running_mean = nets[1][1].running_mean.clone()
    with pytest.raises(RuntimeError, match=r"agent 1: DQNLoss .*running_mean' is a separate "
                                           r"copy .*will not see the next mix.*Fix: build"):
        mixer.verify()
    nets[0][1].running_mean.fill_(3.0)
    mixer.mix()
    torch.testing.assert_close(nets[1][1].running_mean, torch.full((8,), 1.75))
    with pytest.raises(RuntimeError, match=r"running_mean' is a separate copy \(max \|diff\| "
                                           r"1.25 .*has diverged"):
        mixer.verify()
    with pytest.raises(RuntimeError, match="holds no complete copy"):
        mixer.verify([losses[0], nn.Linear(2, 2)])
    with pytest.raises(ValueError, match="one per agent"):
        mixer.verify([losses[0]])


def test_stacked_tensordict_input_keeps_leaf_identity():
    nets = make_agents(4)
    params = TensorDict.from_modules(*nets, as_module=True)
    leaf = params["conv", "weight"]
    ref = consensus_step(params.detach().clone(), Topology.ring(4))
    mixer = ConsensusMixer(params, Topology.ring(4))
    assert params["conv", "weight"] is leaf
    mixer.mix()
    torch.testing.assert_close(leaf.detach(), ref["conv", "weight"])
    # functional forward through the stacked params sees the mixed values
    base = copy.deepcopy(nets[0]).to("meta")
    x = torch.randn(2, 2, 5, 5)
    with params[2].to_module(base):
        y = base.eval()(x)
    assert torch.isfinite(y).all()
    torch.testing.assert_close(
        params["bn", "running_mean"], ref["bn", "running_mean"], rtol=1e-6, atol=1e-6
    )
    assert torch.equal(params["bn", "num_batches_tracked"], ref["bn", "num_batches_tracked"])


def test_consensus_step_functional():
    td = TensorDict({"a": torch.randn(3, 4, 2), "n": torch.arange(3)}, batch_size=[3])
    topo = Topology.line(3)
    out = consensus_step(td, topo, steps=2)
    w2 = topo.mixing_matrix.matrix_power(2).float()
    torch.testing.assert_close(out["a"], torch.einsum("mk,kij->mij", w2, td["a"]))
    assert torch.equal(out["n"], td["n"])
    a0 = td["a"].clone()
    leaf = td["a"]
    assert consensus_step(td, topo.mixing_matrix, inplace=True) is td
    assert td["a"] is leaf
    torch.testing.assert_close(td["a"], torch.einsum("mk,kij->mij", topo.mixing_matrix.float(), a0))
    with pytest.raises(ValueError, match="leading agent dim"):
        consensus_step(TensorDict({"a": torch.randn(2, 4)}, batch_size=[]), topo)


def test_structure_validation():
    nets = make_agents(2)
    with pytest.raises(ValueError, match="different parameter structure"):
        ConsensusMixer([nets[0], nn.Linear(3, 2)], Topology.complete(2))
    with pytest.raises(ValueError, match="differs from agent 0"):
        other = SmallNet()
        other.head = nn.Linear(3, 3)
        ConsensusMixer([nets[0], other], Topology.complete(2))
    with pytest.raises(ValueError, match="share the storage"):
        ConsensusMixer([nets[0], nets[0]], Topology.complete(2))
    with pytest.raises(ValueError, match="holds 2"):
        ConsensusMixer(nets, Topology.complete(3))
    with pytest.raises(ValueError, match="single nn.Module"):
        ConsensusMixer(nets[0], Topology.complete(1))


def test_replaced_storage_is_still_mixed_where_the_module_reads_it():
    nets = make_agents(2)
    mixer = ConsensusMixer(nets, Topology.complete(2))
    nets[1].conv.weight.data = nets[1].conv.weight.data.clone()  # what .to() does
    nets[0].load_state_dict(copy.deepcopy(nets[0].state_dict()), assign=True)
    mixer.mix()
    torch.testing.assert_close(nets[0].conv.weight, nets[1].conv.weight)
    torch.testing.assert_close(nets[0].bn.running_var, nets[1].bn.running_var)
    nets[1].head = nn.Linear(3, 4)
    with pytest.raises(RuntimeError, match=r"agent 1: tensor 'param:head.weight' is now "
                                           r"shape=\(4, 3\).*Fix: build the mixer again"):
        mixer.mix()


def test_topology_schedule_in_mixer():
    from csar_torchrl.consensus import TopologySchedule

    m1 = Topology.from_edges([(0, 1), (2, 3)], check_convergence=False)
    m2 = Topology.from_edges([(1, 2), (3, 0)], check_convergence=False)
    x = torch.tensor([[0.0], [1.0], [2.0], [7.0]])
    params = TensorDict({"x": x.clone()}, batch_size=[4])
    mixer = ConsensusMixer(params, TopologySchedule([m1, m2]))
    mixer.mix()  # pairs (0,1), (2,3) average -> 0.5, 0.5, 4.5, 4.5
    torch.testing.assert_close(params["x"].flatten(), torch.tensor([0.5, 0.5, 4.5, 4.5]))
    mixer.mix()  # pairs (1,2), (3,0) -> all 2.5
    torch.testing.assert_close(params["x"].flatten(), torch.full((4,), 2.5))
    assert mixer.num_mixes == 2

"""D9: one agent's NaN / inf must not reach the others; a refused mix changes nothing (bitwise)."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, NonFiniteAgentError, Topology
from csar_torchrl.consensus.finite import find_nonfinite


def _nets(m=4):
    torch.manual_seed(0)
    return [nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4), nn.Linear(4, 2)) for _ in range(m)]


def _bits(module_or_td):
    items = (module_or_td.state_dict().items() if isinstance(module_or_td, nn.Module)
             else module_or_td.items(True, True))
    return {k: v.detach().clone().reshape(-1).view(torch.uint8) for k, v in items}


def _same_bits(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_a_nonfinite_agent_refuses_the_mix_and_changes_no_agent(bad):
    nets = _nets()
    with torch.no_grad():
        nets[2][2].weight[1, 0] = bad  # agent 2: not a neighbour of agent 0 on the ring
    before = [_bits(n) for n in nets]
    mixer = ConsensusMixer(nets, Topology.ring(4), agent_names=["sim0", "sim1", "sim2", "real"])
    with pytest.raises(NonFiniteAgentError) as info:
        mixer.mix()
    msg = str(info.value)
    assert "agent 2 ('sim2') holds NaN or inf in 'param:2.weight'" in msg, msg
    assert "no parameter of any agent was written" in msg
    assert "restore the agents from their last checkpoint" in msg and "learning rate" in msg
    assert info.value.agents == {2: "param:2.weight"}
    assert isinstance(info.value, ValueError)
    assert all(_same_bits(b, _bits(n)) for b, n in zip(before, nets, strict=True))
    assert mixer.num_mixes == 0


def test_a_nonfinite_buffer_is_named_and_several_agents_are_listed():
    nets = _nets()
    with torch.no_grad():
        nets[1][1].running_var[0] = float("nan")
        nets[3][0].bias[0] = float("inf")
    with pytest.raises(NonFiniteAgentError) as info:
        ConsensusMixer(nets, Topology.complete(4)).mix()
    assert info.value.agents == {1: "buffer:1.running_var", 3: "param:0.bias"}
    assert "agent 1 holds NaN or inf in 'buffer:1.running_var'" in str(info.value)


def test_stacked_tensordict_refuses_too():
    nets = _nets(3)
    td = TensorDict.from_modules(*nets, as_module=True)
    with torch.no_grad():
        td["0", "weight"][1, 2, 0] = float("nan")
    before = _bits(td)
    mixer = ConsensusMixer(td, Topology.line(3))
    with pytest.raises(NonFiniteAgentError, match=r"agent 1 holds NaN or inf in '0\.weight'"):
        mixer.mix()
    assert _same_bits(before, _bits(td))


def test_cta_hook_refuses_before_the_optimizer_step():
    nets = _nets(2)
    opts = [torch.optim.SGD(n.parameters(), lr=0.1) for n in nets]
    hook = ConsensusHook(ConsensusMixer(nets, Topology.complete(2)), order="cta")
    hook.register_optimizer(*opts)
    for n in nets:
        n(torch.randn(5, 3)).sum().backward()
    with torch.no_grad():
        nets[0][0].weight[0, 0] = float("nan")
    before = [_bits(n) for n in nets]
    with pytest.raises(NonFiniteAgentError, match="agent 0"):
        opts[0].step()  # the hook's pre-step mix raises: this step does not run
    assert all(_same_bits(b, _bits(n)) for b, n in zip(before, nets, strict=True))
    assert hook.num_mixes == 0


def test_large_finite_values_whose_sum_overflows_still_mix():
    nets = [nn.Linear(2, 2) for _ in range(2)]
    with torch.no_grad():
        for n in nets:
            n.weight.fill_(3e38)  # the check's fast path (sum) overflows to inf; values finite
    assert find_nonfinite([dict(n.named_parameters()) for n in nets], ["weight", "bias"]) == {}
    ConsensusMixer(nets, Topology.complete(2)).mix()
    assert torch.isfinite(nets[0].weight).all()


def test_identity_mix_and_check_finite_false_do_not_check():
    nets = _nets(2)
    with torch.no_grad():
        nets[0][0].weight[0, 0] = float("nan")
    ConsensusMixer(nets, Topology.empty(2)).mix()  # W = I writes nothing: nothing to spread
    ConsensusMixer(nets, Topology.complete(2), check_finite=False).mix()  # unchecked: it spreads
    assert torch.isnan(nets[1][0].weight[0, 0])


def test_agent_names_must_match_the_agents():
    with pytest.raises(ValueError, match="agent_names must give 2 names"):
        ConsensusMixer(_nets(2), Topology.complete(2), agent_names=["a"])

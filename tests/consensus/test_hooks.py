import warnings

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, Topology

# Hand-computed example: 3 agents on a line (Metropolis weights 1/3), one scalar each,
# loss_m = 0.5 * c_m * psi_m^2 so Gamma_m = c_m * psi_m, plain SGD with alpha = 0.1.
#   W = [[2/3, 1/3, 0], [1/3, 1/3, 1/3], [0, 1/3, 2/3]], psi_0 = [1, 2, 4], c = [1, 2, 3]
#   Gamma_0 = [1, 4, 12]
#   CTA: W psi - alpha Gamma   = [4/3 - 0.1, 7/3 - 0.4, 10/3 - 1.2] = [1.2333, 1.9333, 2.1333]
#   ATC: W (psi - alpha Gamma) = W [0.9, 1.6, 2.8]               = [1.1333, 1.7667, 2.4]
PSI0 = [1.0, 2.0, 4.0]
C = [1.0, 2.0, 3.0]
ALPHA = 0.1
CTA_1 = [4 / 3 - 0.1, 7 / 3 - 0.4, 10 / 3 - 1.2]
ATC_1 = [0.9 * 2 / 3 + 1.6 / 3, (0.9 + 1.6 + 2.8) / 3, 1.6 / 3 + 2.8 * 2 / 3]


class Scalar(nn.Module):
    def __init__(self, v):
        super().__init__()
        self.psi = nn.Parameter(torch.tensor(v))


def setup(order, n_opts=1, every=1):
    agents = [Scalar(v) for v in PSI0]
    if n_opts == 1:
        opts = [torch.optim.SGD([a.psi for a in agents], lr=ALPHA)]
    else:
        opts = [torch.optim.SGD(a.parameters(), lr=ALPHA) for a in agents]
    hook = ConsensusHook(ConsensusMixer(agents, Topology.line(3)), order=order, every=every)
    return agents, opts, hook


def backward_all(agents):
    for a, c in zip(agents, C, strict=True):
        a.psi.grad = None
        (0.5 * c * a.psi**2).backward()


def values(agents):
    return [a.psi.item() for a in agents]


def reference(order, steps, every=1):
    w = Topology.line(3).mixing_matrix
    psi = torch.tensor(PSI0, dtype=torch.float64)
    c = torch.tensor(C, dtype=torch.float64)
    for t in range(steps):  # iterations 0, every, 2 * every, ... mix
        g = c * psi
        mix = t % every == 0
        if order == "cta":
            psi = (w @ psi if mix else psi) - ALPHA * g
        else:
            psi = psi - ALPHA * g
            psi = w @ psi if mix else psi
    return psi.tolist()


@pytest.mark.parametrize("order,expected", [("cta", CTA_1), ("atc", ATC_1)])
def test_by_hand_matches_hand_computed(order, expected):
    agents, (opt,), hook = setup(order)
    backward_all(agents)
    hook.before_step()
    opt.step()
    hook.after_step()
    assert values(agents) == pytest.approx(expected, abs=1e-6)
    assert hook.num_mixes == 1


@pytest.mark.parametrize("order", ["cta", "atc"])
@pytest.mark.parametrize("n_opts", [1, 3])
def test_optimizer_hooks_several_steps(order, n_opts):
    agents, opts, hook = setup(order, n_opts=n_opts)
    hook.register_optimizer(*opts)
    for _ in range(4):
        backward_all(agents)  # every Gamma_t at psi_t, before any step
        for o in opts:
            o.step()
    assert values(agents) == pytest.approx(reference(order, 4), abs=1e-5)
    assert hook.num_mixes == 4
    first = values(agents)
    if order == "cta":
        assert first != pytest.approx(reference("atc", 4), abs=1e-4)
    hook.remove()
    backward_all(agents)
    for o in opts:
        o.step()
    assert hook.num_mixes == 4


def stepped(order, iterations, every=1):
    """setup() with its one optimizer registered on the hook, stepped ``iterations`` times."""
    agents, (opt,), hook = setup(order, every=every)
    hook.register_optimizer(opt)
    for _ in range(iterations):
        backward_all(agents)
        opt.step()
    return agents, opt, hook


def test_every_k():
    agents, _, hook = stepped("atc", 5, every=2)
    assert hook.num_mixes == 3 and hook.num_iterations == 5  # iterations 0, 2, 4
    assert values(agents) == pytest.approx(reference("atc", 5, every=2), abs=1e-5)


def test_optimizer_stepped_twice_in_a_round_raises():
    agents, opts, hook = setup("cta", n_opts=3)
    hook.register_optimizer(opts)
    backward_all(agents)
    opts[0].step()
    with pytest.raises(RuntimeError, match="stepped twice"):
        opts[0].step()


def test_stacked_params_optimizer_cta():
    # one optimizer over a stacked parameter TensorDict (leading dim M)
    params = TensorDict({"psi": nn.Parameter(torch.tensor(PSI0))}, batch_size=[3])
    leaf = params["psi"]
    opt = torch.optim.SGD([leaf], lr=ALPHA)
    hook = ConsensusHook(ConsensusMixer(params, Topology.line(3)), order="cta")
    hook.register_optimizer(opt)
    (0.5 * torch.tensor(C) * leaf**2).sum().backward()
    opt.step()
    assert leaf.tolist() == pytest.approx(CTA_1, abs=1e-6)


def test_state_dict_and_validation():
    _, _, hook = stepped("atc", 2, every=3)
    sd = hook.state_dict()
    _, _, hook2 = setup("atc", every=3)
    hook2.load_state_dict(sd)
    # every=3 mixes at iterations 0, 3, 6, ...: one mix in iterations 0 and 1
    assert hook2.num_iterations == 2 and hook2.num_mixes == 1 and hook2.mixer.num_mixes == 1
    hook2()  # iteration 2: no mix
    assert hook2.num_mixes == 1
    hook2()  # iteration 3
    assert hook2.num_mixes == 2 and hook2.mixer.num_mixes == 2
    with pytest.raises(ValueError, match="order must be"):
        ConsensusHook(hook.mixer, order="both")
    with pytest.raises(ValueError, match="every must be"):
        ConsensusHook(hook.mixer, every=0)


# --------------------------------------------------------------------- CTA on stale gradients
def _per_agent_sota_loop(hook, agents, opts, iterations, *, zero_grad_after):
    """The single-agent sota loop copied once per agent: backward -> mix -> step, agent by agent."""
    for _ in range(iterations):
        for a, c, opt in zip(agents, C, opts, strict=True):
            if not zero_grad_after:
                opt.zero_grad()
            (0.5 * c * a.psi**2).backward()
            hook.before_step()
            opt.step()
            hook.after_step()
            if zero_grad_after:
                opt.zero_grad()


@pytest.mark.parametrize("zero_grad_after", [True, False])
def test_cta_per_agent_loop_mixing_before_other_agents_backward_raises(zero_grad_after):
    agents, opts, hook = setup("cta", n_opts=3)
    with pytest.raises(RuntimeError, match=r"stale gradients: agent\(s\) \[1, 2\] received no "
                                           r"gradient since the last mix, agent\(s\) \[0\] did"
                                           r".*Fix: run every agent's backward first"):
        _per_agent_sota_loop(hook, agents, opts, 1, zero_grad_after=zero_grad_after)


@pytest.mark.parametrize("zero_grad_after", [True, False])
def test_cta_per_agent_loop_on_registered_optimizers_raises(zero_grad_after):
    """register_optimizer(*opts) and each agent's backward right before its own step."""
    agents, opts, hook = setup("cta", n_opts=3)
    hook.register_optimizer(*opts)
    with pytest.raises(RuntimeError, match="would step on stale gradients"):
        for _ in range(3):
            for a, c, opt in zip(agents, C, opts, strict=True):
                if not zero_grad_after:
                    opt.zero_grad()
                (0.5 * c * a.psi**2).backward()
                opt.step()
                if zero_grad_after:
                    opt.zero_grad()


def test_cta_stale_gradients_warn_and_ignore_and_the_right_loop_is_silent():
    agents, opts, hook = setup("cta", n_opts=3)
    hook.stale_gradients = "warn"
    with pytest.warns(UserWarning, match="would step on stale gradients"):
        _per_agent_sota_loop(hook, agents, opts, 1, zero_grad_after=True)
    agents, opts, hook = setup("cta", n_opts=3)
    hook.stale_gradients = "ignore"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _per_agent_sota_loop(hook, agents, opts, 2, zero_grad_after=True)
        # the right CTA loop: every backward, then the mix, then every step
        agents, opts, hook = setup("cta", n_opts=3)
        for _ in range(3):
            for o in opts:
                o.zero_grad()
            backward_all(agents)
            hook.before_step()
            for o in opts:
                o.step()
            hook.after_step()
    assert values(agents) == pytest.approx(reference("cta", 3), abs=1e-5)
    with pytest.raises(ValueError, match="stale_gradients must be"):
        ConsensusHook(hook.mixer, stale_gradients="yes")

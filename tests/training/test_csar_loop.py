"""The CSAR iteration: consensus formula (CTA / ATC), strategies that never mix, switching."""

from __future__ import annotations

import pytest
import torch

from csar_torchrl.consensus import ConsensusMixer
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import (
    AgentConfig,
    CSARLoop,
    PixelDQNAgent,
    SuccessTracker,
    make_topology,
    robot_layout,
    steps_to_threshold,
    windowed_success,
)
from tests.fake_backend import FakeCubeBackend, fake_suction_env

H = 16


def _agents(m, momentum=0.0, lr=0.05):
    torch.manual_seed(0)
    return [
        PixelDQNAgent(SuctionNet("lite", heightmap_size=H, lite_width=4),
                      action_spec=fake_suction_env(H).action_spec, config=AgentConfig(
                          lr=lr, momentum=momentum, batch_size=2, replay_capacity=50))
        for _ in range(m)
    ]


def _flat_params(agent):
    return torch.cat([p.detach().reshape(-1) for p in agent.net.parameters()])


def _flat_grads(agent):
    return torch.cat([p.grad.detach().reshape(-1) for p in agent.net.parameters()])


@pytest.mark.parametrize("order", ["cta", "atc"])
def test_iteration_applies_consensus_formula(order):
    """psi_{t+1} = W psi_t - alpha Gamma_t (CTA) or W (psi_t - alpha Gamma_t) (ATC)."""
    m, lr = 3, 0.05
    agents = _agents(m, lr=lr)
    # make the agents differ so that mixing is visible
    with torch.no_grad():
        for k, a in enumerate(agents):
            for p in a.net.parameters():
                p.add_(0.1 * k * torch.randn_like(p))
    topo = make_topology("star", m)
    w = topo.mixing_matrix.to(torch.float32)
    mixer = ConsensusMixer([a.net for a in agents], topo)
    loop = CSARLoop(agents, envs=[fake_suction_env(H) for _ in range(m)],
                    names=["sim0", "sim1", "real"], mixer=mixer, order=order)
    loop.reset(seed=3)
    for _ in range(3):
        psi = torch.stack([_flat_params(a) for a in agents])
        loop.step()
        grad = torch.stack([_flat_grads(a) for a in agents])
        new = torch.stack([_flat_params(a) for a in agents])
        expected = w @ psi - lr * grad if order == "cta" else w @ (psi - lr * grad)
        assert grad.abs().sum() > 0
        torch.testing.assert_close(new, expected, rtol=1e-5, atol=1e-6)
        # and it is not the other order (the test can tell them apart)
        other = w @ (psi - lr * grad) if order == "cta" else w @ psi - lr * grad
        assert not torch.allclose(new, other, rtol=1e-6, atol=1e-8)
    assert loop.num_mixes == 3


def test_no_mixer_means_independent_sgd():
    agents = _agents(2, lr=0.05)
    loop = CSARLoop(agents, envs=[fake_suction_env(H), fake_suction_env(H)],
                    names=["sim0", "real"])
    loop.reset(seed=0)
    psi = [_flat_params(a) for a in agents]
    loop.step()
    for a, p in zip(agents, psi, strict=True):
        torch.testing.assert_close(_flat_params(a), p - 0.05 * _flat_grads(a))
    assert loop.num_mixes == 0


def test_shared_replay_one_agent_two_envs():
    (agent,) = _agents(1)
    layout = robot_layout("shared_replay", 2)
    loop = CSARLoop([agent], envs=[fake_suction_env(H) for _ in layout.names],
                    names=layout.names, agent_of_env=layout.agent_of_env)
    loop.reset(seed=0)
    out = loop.step()
    assert set(out) == {"sim0", "sim1", "real"}
    assert len(agent.replay_buffer) == 3  # sim and real transitions in one replay
    assert agent.step == 1                # one optimizer step per iteration


def test_layouts():
    assert robot_layout("sim_to_real", 3) == robot_layout("sim_to_real", 0)
    lay = robot_layout("sim_and_real", 3)
    assert lay.names == ("sim0", "sim1", "sim2", "real") and lay.mixes and lay.num_agents == 4
    assert not robot_layout("sim_to_real", 3).mixes
    assert not robot_layout("shared_replay", 3).mixes
    with pytest.raises(ValueError, match="strategy"):
        robot_layout("sim_and_rael", 3)
    # star: the real robot (last) is connected with every sim robot, sims only with it
    a = make_topology("star", 4).adjacency
    assert (a[3, :3] > 0).all() and (a[:3, :3] == 0).all()
    # the real robot's own weight fixed (the self-weight study): 0.5 of 1, the rest to 3 edges
    w = make_topology("star", 4, center_self_weight=0.5).mixing_matrix
    assert w[3, 3].item() == pytest.approx(0.5) and w[0, 3].item() == pytest.approx(1 / 6)
    with pytest.raises(ValueError, match="has no centre"):
        make_topology("ring", 4, center_self_weight=0.5)


def test_metrics():
    s = [0, 1, 1, 1, 1, 0, 1, 1]
    assert windowed_success(s, 4).tolist()[3] == 0.75
    assert steps_to_threshold(s, threshold=0.8, window=4) == 5
    assert steps_to_threshold([1, 1], threshold=0.8, window=4) is None  # too few attempts
    tr = SuccessTracker(["real"], window=4)
    for v in s:
        tr.update("real", v)
    assert tr.steps_to_threshold("real") == 5 and tr.rate("real") == 0.75
    tr2 = SuccessTracker(["real"], window=4)
    tr2.load_state_dict(tr.state_dict())
    assert tr2.history == tr.history
    with pytest.raises(ValueError, match="unknown agent"):
        tr.update("sim0", True)


class _FaultyBackend(FakeCubeBackend):
    """Raises a robot fault in a scene reset once, like RealUR5Env's 'no free spot'."""

    faults = 1

    def __init__(self, **kw):
        super().__init__(**kw)
        self.resets = 0

    def reset_scene(self):
        from csar_torchrl.envs.real.interfaces import HardwareError

        self.resets += 1
        if self.resets > 1 and _FaultyBackend.faults > 0:
            _FaultyBackend.faults -= 1
            raise HardwareError("no free spot left in the workspace to put an object down.")
        super().reset_scene()


def _faulty_env(seed=0):
    return fake_suction_env(H, max_steps=2, seed=seed, backend=_FaultyBackend)


def test_robot_fault_rebuilds_env_and_retries_pick():
    from csar_torchrl.envs.real.interfaces import HardwareError

    (agent,) = _agents(1)
    built = []

    def factory(seed):
        built.append(seed)
        return _faulty_env(seed)

    _FaultyBackend.faults = 1
    loop = CSARLoop([agent], envs=[factory(0)], names=["real"], env_factories=[factory],
                    recover_from=(HardwareError,))
    loop.reset(seed=0)
    with pytest.warns(UserWarning, match="rebuilding its env"):
        outs = [loop.step() for _ in range(4)]  # the episode ends at step 2 -> faulty reset
    assert loop.num_recoveries == 1 and len(built) == 2 and len(outs) == 4
    assert len(agent.replay_buffer) == 4  # the faulted pick was retried, not lost
    _FaultyBackend.faults = 1
    strict = CSARLoop([agent], envs=[_faulty_env()], names=["real"])
    strict.reset(seed=0)
    with pytest.raises(HardwareError):
        for _ in range(4):
            strict.step()


@pytest.mark.parametrize("order", ["cta", "atc"])
def test_target_copies_the_mixed_parameters(order):
    """A hard target copy in an iteration takes psi_{t+1}, after the mix, in both orders; so
    does the averaged deploy copy (its first update copies)."""
    torch.manual_seed(0)
    agents = [
        PixelDQNAgent(SuctionNet("lite", heightmap_size=H, lite_width=4),
                      action_spec=fake_suction_env(H).action_spec, config=AgentConfig(
                          lr=0.05, momentum=0.0, batch_size=2, replay_capacity=50,
                          target_update_interval=1, average_decay=0.9))
        for _ in range(3)
    ]
    with torch.no_grad():
        for k, a in enumerate(agents):
            for p in a.net.parameters():
                p.add_(0.1 * k * torch.randn_like(p))
    mixer = ConsensusMixer([a.net for a in agents], make_topology("star", 3))
    loop = CSARLoop(agents, envs=[fake_suction_env(H) for _ in range(3)],
                    names=["sim0", "sim1", "real"], mixer=mixer, order=order)
    loop.reset(seed=1)
    loop.step()
    for a in agents:
        target = a.loss_module.target_value_network_params
        online = a.loss_module.value_network_params
        for key, value in online.items(include_nested=True, leaves_only=True):
            if value.is_floating_point():
                torch.testing.assert_close(target.get(key), value, rtol=0, atol=0)
        averaged = dict(a.averaged_net.module.named_parameters())
        for name, value in a.net.named_parameters():
            torch.testing.assert_close(averaged[name], value, rtol=0, atol=0)


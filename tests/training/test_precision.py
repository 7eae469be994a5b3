"""Compute precision of PixelDQNAgent: bf16 compute over float32 master weights, the acting copy.

Small nets only (lite, 32x32 heightmaps; the paper net at 32x32 for the BatchNorm fold).
"""

import logging

import pytest
import torch
from torchrl.envs.utils import step_mdp

from csar_torchrl.consensus import ConsensusMixer, Topology
from csar_torchrl.modules import InferenceCopy, SuctionNet, bf16_support, resolve_precision
from csar_torchrl.modules import precision as precision_mod
from csar_torchrl.training import AgentConfig, PixelDQNAgent
from csar_torchrl.training.checkpoint import load_checkpoint, save_checkpoint
from tests.fake_backend import fake_suction_env

H = 32


def _agent(env, precision, **kw):
    net = SuctionNet("lite", heightmap_size=H, lite_width=4, lite_stride=2)
    kw.setdefault("batch_size", 4)
    return PixelDQNAgent(net, action_spec=env.action_spec,
                         config=AgentConfig(precision=precision, **kw))


def _play(agent, env, td, steps):
    out = []
    for _ in range(steps):
        td = env.step(agent.act(td))
        agent.add(td)
        out.append(agent.train_step())
        td = step_mdp(td)
        if bool(td["done"]):
            td = env.reset()
    return td, out


def _fresh_q(agent, td):
    """The Q map the master net gives now (eval mode, float32, no copy involved)."""
    was = agent.net.training
    agent.net.eval()
    with torch.no_grad():
        q = agent.net(td["color_heightmap"], td["depth_heightmap"]).flatten(-3)
    agent.net.train(was)
    return q


def _acted_q(agent, td):
    return agent.act(td.clone(), explore=False)["action_value"]


def _floating(obj):
    if torch.is_tensor(obj):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _floating(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            yield from _floating(v)


def test_bf16_agent_trains_with_fp32_master_grads_and_optimizer_state():
    env = fake_suction_env(H)
    torch.manual_seed(0)
    agent = _agent(env, "bf16", momentum=0.9)
    assert agent.precision == "bf16" and agent.compute_dtype == torch.bfloat16
    before = [p.detach().clone() for p in agent.net.parameters()]
    td, outs = _play(agent, env, env.reset(), 4)
    assert all(torch.isfinite(torch.tensor(o["loss"])) for o in outs)
    assert all(p.dtype == torch.float32 for p in agent.net.parameters())
    assert all(b.dtype == torch.float32 for b in agent.net.buffers() if b.is_floating_point())
    assert all(p.grad.dtype == torch.float32 for p in agent.net.parameters())
    moments = [s["momentum_buffer"] for s in agent.optimizer.state.values()]
    assert moments and all(m.dtype == torch.float32 for m in moments)
    moved = [not torch.equal(a, p.detach()) for a, p in zip(before, agent.net.parameters(),
                                                            strict=True)]
    assert sum(moved) > len(moved) // 2  # the bf16 gradients reached the master weights
    # the acting copy is bf16; the Q values it hands out are float32
    assert agent.acting_net.net.head[-1].weight.dtype == torch.bfloat16
    out = agent.act(td.clone(), explore=False)
    assert out["action_value"].dtype == torch.float32
    assert not out["action_value"].is_inference()  # envs / replay may update it in place


def test_bf16_q_map_matches_fp32_within_bf16_rounding():
    env = fake_suction_env(H)
    torch.manual_seed(0)
    a32 = _agent(env, "fp32")
    a16 = _agent(env, "bf16")
    a16.load_state_dict(a32.state_dict())
    td = env.reset()
    q32, q16 = _acted_q(a32, td), _acted_q(a16, td)
    assert not torch.equal(q32, q16)  # bf16 really computed in bf16
    scale = q32.abs().max()
    assert (q32 - q16).abs().max() < 0.05 * scale
    # and the losses of one training batch agree too
    a32.add(env.step(a32.act(td.clone())))
    a16.add(a32.replay_buffer[0].clone())
    a32.batch_size = a16.batch_size = 0
    l32, l16 = a32.backward()["loss"], a16.backward()["loss"]
    assert l16 == pytest.approx(l32, rel=0.1)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_acting_copy_follows_optimizer_steps_mixes_and_loads(precision):
    """The acting copy must never lag behind the master net (a stale copy fails here)."""
    env = fake_suction_env(H)
    torch.manual_seed(0)
    agents = [_agent(env, precision, lr=0.05, momentum=0.0) for _ in range(2)]
    with torch.no_grad():  # make the two agents clearly different before mixing
        for p in agents[1].net.parameters():
            p.add_(0.2 * torch.randn_like(p))
    mixer = ConsensusMixer([a.net for a in agents], Topology.complete(2))
    td = env.reset()
    tol = dict(atol=0.02 * float(_fresh_q(agents[0], td).abs().max()), rtol=0.0)

    def check(a, old):
        new = _acted_q(a, td)
        torch.testing.assert_close(new, _fresh_q(a, td), **tol)
        assert (new - old).abs().max() > 5 * tol["atol"]  # the change was big enough to see

    q0 = _acted_q(agents[0], td)
    mixer.mix()  # consensus: psi_0 <- (psi_0 + psi_1) / 2, in place
    check(agents[0], q0)
    # optimizer step (after backward, which also updates the BatchNorm running statistics)
    q0 = _acted_q(agents[0], td)
    agents[0].add(env.step(agents[0].act(td.clone())))
    for _ in range(3):
        agents[0].train_step()
    check(agents[0], q0)
    # load_state_dict of another agent's weights
    q0 = _acted_q(agents[0], td)
    agents[0].load_state_dict(agents[1].state_dict() | {"config": agents[0].state_dict()[
        "config"]})
    check(agents[0], q0)
    # unchanged master: no refresh, the same values
    n = agents[0].acting_net.num_refreshes
    torch.testing.assert_close(_acted_q(agents[0], td), _acted_q(agents[0], td))
    assert agents[0].acting_net.num_refreshes == n


def test_checkpoints_stay_fp32(tmp_path):
    env = fake_suction_env(H)
    agent = _agent(env, "bf16")
    _play(agent, env, env.reset(), 3)
    path = tmp_path / "agent.pt"
    save_checkpoint(path, {"agent": agent.state_dict()})
    state = load_checkpoint(path)["agent"]
    floats = [t for t in _floating(state) if t.is_floating_point()]
    assert floats and all(t.dtype == torch.float32 for t in floats)
    assert state["config"]["precision"] == "bf16"
    # a bf16 checkpoint loads into an fp32 agent (and back): precision is not structural
    other = _agent(env, "fp32")
    other.load_state_dict(state)
    td = env.reset()
    torch.testing.assert_close(_fresh_q(other, td), _fresh_q(agent, td))


def test_inference_copy_folds_batchnorm_of_the_paper_net():
    torch.manual_seed(0)
    net = SuctionNet("paper", heightmap_size=H)
    c = torch.randint(0, 256, (3, 3, H, H), dtype=torch.uint8)
    d = torch.rand(3, 1, H, H) * 0.05
    net.train()
    with torch.no_grad():
        for _ in range(3):  # non-trivial running statistics
            net(c, d)
    net.eval()
    fast = InferenceCopy(net, dtype=torch.float32)
    assert len(fast._folds) == 40  # stem + 8 blocks x 2 + 3 downsamples, in each of 2 trunks
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.net.color_trunk.modules())
    with torch.inference_mode():
        torch.testing.assert_close(fast(c, d), net(c, d), atol=1e-4, rtol=1e-4)
    assert all(not p.requires_grad for p in fast.parameters())
    assert fast.net.color_trunk[0].weight.is_contiguous(memory_format=torch.channels_last)
    # the master is untouched: still has its BatchNorms and requires grad
    assert isinstance(net.color_trunk[1], torch.nn.BatchNorm2d)
    assert all(p.requires_grad for p in net.parameters())
    assert "net.color_trunk.0.weight" in fast.state_dict() and len(net.state_dict()) > 0


@pytest.mark.parametrize(("flags", "expected"), [
    ({"avx512f", "avx512bw", "amx_bf16", "amx_tile"}, "bf16"),
    ({"avx512f", "avx512_bf16"}, "bf16"),
    ({"avx512f", "avx512bw", "avx512vl"}, "fp32"),  # AVX512 without BF16: emulated, slower
    (set(), "fp32"),
])
def test_auto_picks_bf16_only_where_the_cpu_has_it(monkeypatch, caplog, flags, expected):
    monkeypatch.setattr(precision_mod, "_cpu_flags", lambda: set(flags))
    with caplog.at_level(logging.INFO, logger="csar_torchrl.modules.precision"):
        agent = _agent(fake_suction_env(H), "auto")
    assert agent.precision == expected
    assert agent.acting_net.dtype == (torch.bfloat16 if expected == "bf16" else torch.float32)
    assert f"-> {expected}" in caplog.text and "precision='auto'" in caplog.text
    # explicit choices are never overridden
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16"


@pytest.mark.parametrize(("capability", "native"), [((9, 0), True), ((7, 5), False)])
def test_auto_on_cuda_checks_native_bf16(monkeypatch, capability, native):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *_: "Mock GPU")
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda *_: capability)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported",
                        lambda including_emulation=True: capability >= (8, 0))
    ok, reason = bf16_support("cuda")
    assert ok is native and "Mock GPU" in reason
    assert resolve_precision("auto", "cuda") == ("bf16" if native else "fp32")


def test_bad_precision_is_explained():
    with pytest.raises(ValueError, match="precision=.fp16.: must be one of fp32, bf16, auto"):
        _agent(fake_suction_env(H), "fp16")


def test_act_in_train_mode_uses_the_master_net():
    env = fake_suction_env(H)
    agent = _agent(env, "bf16", act_in_eval_mode=False)
    assert agent.acting_net is None
    stats = agent.net.head[0].running_mean.clone()
    out = agent.act(env.reset(), explore=False)  # train-mode BatchNorm updates the statistics
    assert not torch.equal(stats, agent.net.head[0].running_mean)
    assert out["action_value"].dtype == torch.float32


def test_config_key_agent_precision_reaches_the_agents(monkeypatch):
    from pathlib import Path

    from omegaconf import OmegaConf

    from csar_torchrl.experiments import build_agents, pretrain_key

    root = Path(__file__).resolve().parents[2] / "recipes" / "config"
    for recipe in ("csar", "csar_distributed", "pretrain_sim"):
        assert OmegaConf.load(root / recipe / "config.yaml").agent.precision == "auto"
    cfg = OmegaConf.load(root / "csar" / "config.yaml")
    cfg.net.heightmap_size = H
    cfg.agent.precision = "bf16"
    (agent,) = build_agents(cfg, fake_suction_env(H).action_spec, 1)
    assert agent.precision == "bf16" and agent.config.precision == "bf16"
    # pre-training caches: the resolved precision is part of the key ("auto" on a CPU without
    # native bf16 is fp32, and so is the agent's default "auto" when the key is left out)
    monkeypatch.setattr(precision_mod, "_cpu_flags", lambda: set())
    left_out = OmegaConf.merge(cfg, {"agent": {"precision": "fp32"}})
    del left_out.agent["precision"]
    keys = {p: pretrain_key(OmegaConf.merge(cfg, {"agent": {"precision": p}}))
            for p in ("fp32", "auto", "bf16")}
    assert keys["fp32"] == keys["auto"] == pretrain_key(left_out) != keys["bf16"]

"""PixelDQNAgent against the real SuctionPickEnv over a fake backend (synthetic cube maps)."""

import collections

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import AgentConfig, PixelDQNAgent
from tests.fake_backend import fake_suction_env

H = 16


def _agent(env, *, width=4, **kw):
    net = SuctionNet("lite", heightmap_size=H, lite_width=width, lite_stride=2)
    kw.setdefault("batch_size", 4)
    return PixelDQNAgent(net, action_spec=env.action_spec, config=AgentConfig(**kw))


def _play(agent, env, td, steps, log=None):
    for _ in range(steps):
        td = agent.act(td)
        td = env.step(td)
        agent.add(td)
        out = agent.train_step()
        if log is not None:
            log.append((int(td["action"]), out["loss"], bool(td["next", "suction_success"])))
        td = step_mdp(td)
        if bool(td["done"]):
            td = env.reset()
    return td


def test_net_loss_optimizer_share_objects():
    env = fake_suction_env(H)
    agent = _agent(env)
    net_params = {id(p) for p in agent.net.parameters()}
    loss_vals = list(agent.loss_module.value_network_params.values(True, True))
    loss_params = {id(v) for v in loss_vals if isinstance(v, torch.nn.Parameter)}
    opt_params = {id(p) for g in agent.optimizer.param_groups for p in g["params"]}
    assert net_params == loss_params == opt_params
    # buffers (BatchNorm running stats) share their storage with the loss's copies ...
    def loss_ptrs():
        return {v.data_ptr() for v in agent.loss_module.value_network_params.values(True, True)}

    assert all(b.data_ptr() in loss_ptrs() for b in agent.net.buffers() if b.numel())
    # ... and stay so after training and after loading a state dict
    _play(agent, env, env.reset(), 2)
    agent.load_state_dict(agent.state_dict())
    assert all(b.data_ptr() in loss_ptrs() for b in agent.net.buffers() if b.numel())
    loss_ids = {id(v) for v in agent.loss_module.value_network_params.values(True, True)}
    assert {id(p) for p in agent.net.parameters()} <= loss_ids


def test_in_place_mixing_is_seen_by_loss_optimizer_and_target():
    """A new value of a parameter between backward and step is seen by the optimizer and the
    target copy, even a rebound ``param.data`` (the consensus mixer writes in place)."""
    env = fake_suction_env(H)
    agent = _agent(env, target_update_interval=1, lr=0.1, momentum=0.0)
    _play(agent, env, env.reset(), 1)
    agent.backward()
    w = agent.net.head[2].weight
    grad = w.grad.clone()
    w.data = torch.full_like(w, 0.25)  # a new tensor: harsher than the mixer's in-place write
    agent.optimizer_step()  # SGD step on the mixed value, then hard target copy
    torch.testing.assert_close(w.detach(), 0.25 - 0.1 * grad)
    target = next(v for k, v in agent.loss_module.target_value_network_params.items(True, True)
                  if k[-3:] == ("head", "2", "weight"))
    torch.testing.assert_close(target, w.detach())


def test_act_explore_and_greedy():
    env = fake_suction_env(H)
    agent = _agent(env, eps_init=1.0, eps_end=1.0)
    td = env.reset()
    acts = {int(agent.act(td.clone())["action"]) for _ in range(10)}
    assert len(acts) > 1  # eps = 1: random
    greedy = {int(agent.act(td.clone(), explore=False)["action"]) for _ in range(3)}
    assert len(greedy) == 1
    assert agent.net.training  # act() restores the training mode


def test_epsilon_anneals_per_optimizer_step():
    env = fake_suction_env(H)
    agent = _agent(env, eps_init=0.5, eps_end=0.1, annealing_num_steps=4)
    assert agent.epsilon == pytest.approx(0.5)
    _play(agent, env, env.reset(), 2)
    assert agent.epsilon == pytest.approx(0.3)
    _play(agent, env, env.reset(), 4)
    assert agent.epsilon == pytest.approx(0.1)
    assert agent.step == 6


def test_batch_is_newest_plus_replay_and_priorities_update():
    env = fake_suction_env(H)
    agent = _agent(env, batch_size=3)
    td = _play(agent, env, env.reset(), 5)
    td = env.step(agent.act(td))
    newest = agent.add(td)
    before = [agent.replay_buffer._sampler._sum_tree[i] for i in range(len(agent.replay_buffer))]
    agent.backward()
    batch = agent._pending
    assert batch.batch_size == (4,)
    assert int(batch["index"][0]) == newest
    assert torch.equal(batch["action"][0], td["action"])
    assert "td_error" in batch.keys()
    agent.optimizer_step()
    after = [agent.replay_buffer._sampler._sum_tree[i] for i in range(len(agent.replay_buffer))]
    changed = {i for i, (a, b) in enumerate(zip(before, after, strict=True)) if a != b}
    assert changed == set(batch["index"].tolist())
    with pytest.raises(RuntimeError, match="backward"):
        agent.optimizer_step()


def test_reward_scale_applies_to_loss_only():
    env = fake_suction_env(H)
    agent = _agent(env, reward_scale=0.5, batch_size=0)
    td = env.reset()
    i, j = env.backend.centre_pixel(0)
    td["action"] = torch.tensor(i * H + j)
    td = env.step(td)
    agent.add(td)
    agent.backward()
    assert float(agent._pending["next", "reward"]) == pytest.approx(1000.0)
    assert float(agent.replay_buffer[0]["next", "reward"]) == pytest.approx(2000.0)


def test_action_mask_is_respected():
    env = fake_suction_env(H, action_mask=True)
    agent = _agent(env, use_action_mask=True, eps_init=0.5)
    td = env.reset()
    for _ in range(8):
        out = agent.act(td.clone(), explore=True)
        assert bool(td["action_mask"][int(out["action"])])
    agent.add(env.step(agent.act(td)))
    agent.train_step()


def test_bad_arguments_are_explained():
    env = fake_suction_env(H)
    with pytest.raises(ValueError, match="optimizer='rmsprop': must be one of sgd, adam"):
        _agent(env, optimizer="rmsprop")
    with pytest.raises(ValueError, match="batch_size"):
        _agent(env, batch_size=-1)
    agent = _agent(env)
    with pytest.raises(RuntimeError, match="add"):
        agent.backward()
    with pytest.raises(ValueError, match="unbatched"):
        agent.add(env.rollout(2))


def test_tiny_config_learns_above_random():
    """Bounded learning check: 150 steps, windowed success well above the random rate."""
    torch.manual_seed(0)
    np.random.seed(0)  # PrioritizedSampler samples with NumPy's global RNG
    env = fake_suction_env(H, num_objects=3)
    env.set_seed(0)
    random_rate = 3 * 3**2 / H**2  # 27 / 256 ~ 0.105: 3 cubes of 3x3 px (less if they overlap)
    agent = _agent(env, width=8, batch_size=8, lr=3e-3, reward_scale=1 / 2000,
                   annealing_num_steps=100)
    log = []
    _play(agent, env, env.reset(), 150, log)
    window = collections.deque((s for *_, s in log), maxlen=50)
    rate = sum(window) / len(window)
    assert rate > 2.5 * random_rate, f"windowed success {rate:.2f} vs random {random_rate:.2f}"


def test_averaged_network_is_the_ema_of_the_final_parameters():
    """Oracle: the EMA computed by hand from snapshots of the net after every step."""
    torch.manual_seed(0)
    env = fake_suction_env(H)
    decay = 0.8
    agent = _agent(env, average_decay=decay, lr=1e-2)
    td = env.reset()
    snapshots = []
    for _ in range(6):
        td = _play(agent, env, td, 1)
        snapshots.append({k: v.detach().clone() for k, v in agent.net.state_dict().items()})
    expected = {k: v.float() for k, v in snapshots[0].items()}  # the first update copies
    for snap in snapshots[1:]:
        expected = {k: decay * expected[k] + (1 - decay) * snap[k].float() for k in expected}
    got = agent.averaged_net.module.state_dict()
    for name in ("color_trunk.0.weight", "head.2.bias", "depth_trunk.1.running_mean"):
        torch.testing.assert_close(got[name], expected[name], rtol=1e-5, atol=1e-6)
        assert not torch.allclose(got[name], agent.net.state_dict()[name])  # not the last net
    # the deployed actor scores with the averaged weights, in eval mode
    actor = agent.deployed_actor()
    assert not actor.training
    obs = env.reset()
    with torch.no_grad():
        q = agent.averaged_net.module.eval()(obs["color_heightmap"][None].float(),
                                             obs["depth_heightmap"][None])
    assert int(actor(obs.clone())["action"]) == int(q.flatten().argmax())
    # state round trip: the average and its count come back; a state without one restarts it
    other = _agent(env, average_decay=decay)
    other.load_state_dict(agent.state_dict())
    assert int(other.averaged_net.n_averaged) == 6
    torch.testing.assert_close(other.averaged_net.module.state_dict()["head.2.bias"],
                               got["head.2.bias"])
    plain = _agent(env).state_dict()
    assert "averaged_net" not in plain and _agent(env).deployed_actor() is None
    other.load_state_dict(plain)
    assert int(other.averaged_net.n_averaged) == 0


@pytest.mark.parametrize("decay", [1.0, -0.1, float("nan"), float("inf")])
def test_bad_average_decay_is_refused(decay):
    with pytest.raises(ValueError, match="average_decay=.*: must be >= 0 and < 1"):
        _agent(fake_suction_env(H), average_decay=decay)


def test_local_exploration_reaches_the_acting_policy_and_the_checkpoint():
    from csar_torchrl.modules import PixelEGreedyModule

    env = fake_suction_env(H)
    torch.manual_seed(0)
    agent = _agent(env, eps_init=1.0, eps_end=1.0, explore_local_fraction=1.0,
                   explore_local_sigma=1.0)
    assert isinstance(agent.exploration_module, PixelEGreedyModule)
    td = env.reset()
    greedy = int(agent.act(td.clone(), explore=False)["action"])
    picks = torch.tensor([int(agent.act(td.clone())["action"]) for _ in range(200)])
    # every exploring pick is next to the greedy pixel (sigma 1: |offset| <= 4 with
    # probability 1 - 6e-5 per axis), and not all on it
    assert ((picks // H - greedy // H).abs() <= 4).all()
    assert ((picks % H - greedy % H).abs() <= 4).all()
    assert (picks != greedy).float().mean() > 0.3
    state = agent.state_dict()
    assert state["config"]["explore_local_fraction"] == 1.0
    other = _agent(env, explore_local_fraction=1.0, explore_local_sigma=1.0)
    other.load_state_dict(state)
    assert float(other.exploration_module.eps) == 1.0


def test_local_exploration_config_keys_and_pretraining_cache_key():
    from pathlib import Path

    from omegaconf import OmegaConf

    from csar_torchrl.experiments import build_agents, pretrain_key

    cfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "recipes" / "config" / "csar"
                         / "config.yaml")
    cfg.net.heightmap_size = H
    # on by default for the sims, off for the real robot's agent (docs/results.md)
    assert cfg.agent.explore_local_fraction > 0.0
    assert cfg.real_agent.explore_local_fraction == 0.0
    off = OmegaConf.merge(cfg, {"agent": {"explore_local_fraction": 0.0}})
    assert pretrain_key(cfg) != pretrain_key(off)  # another exploration, another pre-training
    (agent,) = build_agents(cfg, fake_suction_env(H).action_spec, 1)
    assert agent.exploration_module.local_fraction == 0.5
    assert agent.exploration_module.local_sigma == cfg.agent.explore_local_sigma


def test_dense_reward_weight_trains_every_pixel_on_the_sims_reward_map():
    """A sim env with ``reward_map=True`` and an agent with ``dense_reward_weight``: the map is
    replayed and scaled like the reward, and training on one transition whose executed pick hit
    the table (so only the dense term knows where the tops are) fits the whole map: the dense
    loss falls and the greedy Q map ranks the scene's best cells above the rest."""
    from csar_torchrl.envs import SimUR5Env
    from csar_torchrl.objectives import DenseRewardDQNLoss

    env = SimUR5Env(heightmap_size=H, heightmap_resolution=0.448 / H, camera="orthographic",
                    motion="kinematic", num_objects=6, object_set="cubes", reward_map=True,
                    seed=1)
    try:
        torch.manual_seed(0)
        agent = _agent(env, width=8, dense_reward_weight=1.0, reward_scale=5e-4, batch_size=4,
                       augment=True, optimizer="adam", lr=3e-3, precision="fp32")
        assert isinstance(agent.loss_module, DenseRewardDQNLoss)
        scene = env.reset()
        table = int(np.flatnonzero(scene["depth_heightmap"].flatten().numpy() < 1e-3)[0])
        td = env.step(scene.clone().set("action", torch.tensor(table)))
        assert float(td["next", "reward"]) == 0.0
        agent.add(td)
        stored = agent.replay_buffer[0]
        assert torch.equal(stored["reward_map"], scene["reward_map"])

        def dense_loss():
            batch = agent._make_batch()
            # scaled in the loss only (the D4 draw moves the map, its sum stays)
            assert float(batch["reward_map"][0].sum()) == pytest.approx(
                float(scene["reward_map"].sum()) * 5e-4, rel=1e-5)
            return float(agent.loss_module(batch)["loss_dense"])

        def margin():
            q = agent.act(scene.clone(), explore=False)["action_value"].detach().flatten()
            best = scene["reward_map"].flatten() >= 1000
            return float(q[best].mean() - q[~best].mean())

        first = dense_loss()
        for _ in range(100):
            agent.backward()
            agent.optimizer_step()
        assert dense_loss() < 0.5 * first
        assert margin() > 0.1
    finally:
        env.close()


def test_dense_reward_config_keys_and_pretraining_cache_key():
    from pathlib import Path

    from omegaconf import OmegaConf

    from csar_torchrl.experiments import build_agents, pretrain_key
    from csar_torchrl.objectives import DenseRewardDQNLoss

    cfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "recipes" / "config" / "csar"
                         / "config.yaml")
    cfg.net.heightmap_size = H
    assert cfg.agent.dense_reward_weight == 0.0  # off by default: the paper's loss
    left_out = OmegaConf.create(OmegaConf.to_container(cfg))
    del left_out.agent["dense_reward_weight"]
    assert pretrain_key(cfg) == pretrain_key(left_out)  # stated at its default = left out
    on = OmegaConf.merge(cfg, {"agent": {"dense_reward_weight": 1.0}})
    assert pretrain_key(on) != pretrain_key(cfg)
    (agent,) = build_agents(on, fake_suction_env(H).action_spec, 1)
    assert isinstance(agent.loss_module, DenseRewardDQNLoss)
    (plain,) = build_agents(cfg, fake_suction_env(H).action_spec, 1)
    assert not isinstance(plain.loss_module, DenseRewardDQNLoss)
    with pytest.raises(ValueError, match="dense_reward_weight"):
        _agent(fake_suction_env(H), dense_reward_weight=float("nan"))


def test_a_refinement_grows_on_a_start_pretrained_without_one():
    """``pretrain.net: {refine_width: 0}``: the default's cached start, loaded into a CSAR net
    with a refinement, computes the start's Q map; any other mismatch is refused."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from csar_torchrl.experiments.pretrain import pretrain_key, pretrain_spec
    from csar_torchrl.training import load_pretrained

    env = fake_suction_env(H)
    try:
        torch.manual_seed(0)
        start = _agent(env)
        td = env.reset()
        _play(start, env, td, 3)
        state = {"net": start.net.state_dict(), "loss": start.loss_module.state_dict()}
        net = SuctionNet("lite", heightmap_size=H, lite_width=4, lite_stride=2, refine_width=4)
        grown = PixelDQNAgent(net, action_spec=env.action_spec, config=AgentConfig(batch_size=4))
        load_pretrained(grown, state)
        start.net.eval()
        grown.net.eval()
        obs = env.reset()
        with torch.no_grad():
            torch.testing.assert_close(grown.net(obs["color_heightmap"], obs["depth_heightmap"]),
                                       start.net(obs["color_heightmap"], obs["depth_heightmap"]))
        refined = {"net": grown.net.state_dict(), "loss": grown.loss_module.state_dict()}
        with pytest.raises(RuntimeError, match="does not fit"):  # a refinement cannot shrink
            load_pretrained(start, refined)
        with pytest.raises(RuntimeError, match="size mismatch"):
            load_pretrained(_agent(env, width=8), state)
    finally:
        env.close()
    cfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "recipes" / "config" / "csar"
                         / "config.yaml")
    assert not cfg.pretrain.net and "refine_width" not in cfg.net  # off by default
    on = OmegaConf.merge(cfg, {"net": {"refine_width": 16}})
    assert pretrain_key(on) != pretrain_key(cfg)  # another cache
    grow = OmegaConf.merge(on, {"pretrain": {"net": {"refine_width": 0}}})
    assert pretrain_spec(grow)["net"]["refine_width"] == 0 and grow.net.refine_width == 16
    assert pretrain_key(grow) == pretrain_key(cfg)  # the default's cache
    # dense labels for CSAR's sims only: the pre-training turns the map and the loss off
    dense = OmegaConf.merge(grow, {"env": {"sim": {"reward_map": True}},
                                   "agent": {"dense_reward_weight": 1.0},
                                   "pretrain": {"env_sim": {"reward_map": False},
                                                "agent": {"dense_reward_weight": 0.0}}})
    assert pretrain_key(dense) == pretrain_key(cfg)

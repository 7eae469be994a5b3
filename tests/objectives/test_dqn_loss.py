import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from csar_torchrl.modules import SuctionNet, make_q_actor
from csar_torchrl.objectives import (
    HardTargetUpdate,
    SoftTargetUpdate,
    TargetBufferSyncWarning,
    make_dqn_loss,
    make_target_updater,
)

H = 16


def _batch(b=4, reward=1.0):
    def obs():
        return dict(color_heightmap=torch.randint(0, 256, (b, 3, H, H), dtype=torch.uint8),
                    depth_heightmap=torch.rand(b, 1, H, H) * 0.05)
    done = torch.zeros(b, 1, dtype=torch.bool)
    return TensorDict(**obs(), action=torch.randint(H * H, (b,)),
                      next=TensorDict(**obs(), reward=torch.full((b, 1), reward), done=done,
                                      terminated=done.clone(), batch_size=[b]),
                      batch_size=[b])


def _setup():
    torch.manual_seed(0)
    net = SuctionNet("lite", heightmap_size=H, lite_width=4, lite_stride=2)
    loss = make_dqn_loss(make_q_actor(net, action_spec=Categorical(H * H)))
    return net, loss


def _online_target(loss):
    vp, tp = loss.value_network_params, loss.target_value_network_params
    keys = list(vp.keys(True, True))
    return ({k: vp.get(k).detach().clone() for k in keys},
            {k: tp.get(k).detach().clone() for k in keys})


def test_loss_config():
    _, loss = _setup()
    assert loss.loss_function == "smooth_l1"
    assert loss.delay_value
    assert float(loss.value_estimator.gamma) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="gamma"):
        make_dqn_loss(make_q_actor(SuctionNet("lite", heightmap_size=H),
                                   action_spec=Categorical(H * H)), gamma=1.5)


def test_td0_target_value():
    """Y = r + 0.5 * max_a Q_target(s', a) for non-terminal, Y = r for terminal."""
    net, loss = _setup()
    td = _batch(2, reward=3.0)
    td["next", "terminated"][1] = True
    td["next", "done"][1] = True
    with torch.no_grad():
        net.train()
        loss(td)  # writes td_error = (Q(s,a) - Y)^2
        with loss.target_value_network_params.to_module(loss.value_network):
            q_next = net(td["next", "color_heightmap"], td["next", "depth_heightmap"])
        with loss.value_network_params.to_module(loss.value_network):
            q = net(td["color_heightmap"], td["depth_heightmap"]).flatten(1)
    # Recompute with the same batch statistics (train mode BN): target = r + 0.5 * max
    y = torch.tensor([3.0 + 0.5 * float(q_next[0].max()), 3.0])
    q_sa = q.gather(1, td["action"].view(-1, 1)).squeeze(1)
    torch.testing.assert_close(td["td_error"].squeeze(-1), (q_sa - y) ** 2, rtol=1e-4, atol=1e-4)


def test_gradient_only_at_executed_pixel():
    net, loss = _setup()
    outs = []

    def keep(module, inputs, out):
        if out.requires_grad:
            out.retain_grad()
            outs.append(out)

    net.register_forward_hook(keep)
    td = _batch(5)
    loss(td)["loss"].backward()
    assert len(outs) == 1, "exactly one differentiable forward (the online one)"
    grad = outs[0].grad.reshape(5, -1)
    nonzero = grad != 0
    assert nonzero.sum(1).tolist() == [1] * 5
    assert nonzero.float().argmax(1).tolist() == td["action"].tolist()
    # and the target network received no gradient
    for _, p in loss.target_value_network_params.items(True, True):
        assert p.grad is None


def test_hard_update_interval_means_what_it_says():
    net, loss = _setup()
    updater = HardTargetUpdate(loss, every=3)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    _, target0 = _online_target(loss)
    copies = []
    for step in range(1, 8):
        opt.zero_grad()
        loss(_batch(3))["loss"].backward()
        opt.step()
        online_before, target_before = _online_target(loss)
        updater.step()
        online, target = _online_target(loss)
        same_as_online = all(torch.equal(online[k], target[k]) for k in online)
        unchanged = all(torch.equal(target_before[k], target[k]) for k in target)
        if same_as_online and not unchanged:
            copies.append(step)
        else:
            assert unchanged, f"target changed at step {step} without a full copy"
    # "online == target" compared every key, BatchNorm running statistics included. (Between
    # copies the target's running stats still move during its own train-mode forward in the
    # loss, which is why target_before is taken after the loss call.)
    assert copies == [3, 6]
    assert any(k[-1] == "running_mean" for k in target0)


def test_soft_update_moves_towards_online():
    net, loss = _setup()
    updater = make_target_updater(loss, kind="soft", tau=0.25)
    assert isinstance(updater, SoftTargetUpdate)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
    online, target = _online_target(loss)
    updater.step()
    _, target_after = _online_target(loss)
    k = next(k for k in online if k[-1] == "weight")
    torch.testing.assert_close(target_after[k], 0.75 * target[k] + 0.25 * online[k])
    with pytest.raises(ValueError, match="'hard' or 'soft'"):
        make_target_updater(loss, kind="polyak")
    with pytest.raises(ValueError, match=">= 1"):
        HardTargetUpdate(loss, every=0)


def test_in_place_writes_reach_the_loss_without_any_tying():
    """The consensus mixer writes into the net's storage; the loss's own buffer objects and the
    net's Parameters see those writes."""
    net, loss = _setup()
    bn = net.head[0]
    with torch.no_grad():
        bn.running_mean.copy_(torch.full_like(bn.running_mean, 3.0))
        net.head[2].weight.fill_(0.5)
    key = next(k for k, v in loss.value_network_params.items(True, True)
               if k[-1] == "running_mean" and v.data_ptr() == bn.running_mean.data_ptr())
    assert torch.all(loss.value_network_params.get(key) == 3.0)
    assert any(v is net.head[2].weight and torch.all(v == 0.5)
               for _, v in loss.value_network_params.items(True, True))


def _copy_steps(updater, loss, num_steps):
    """The ``step()`` calls (1-based) after which the target's parameters equal the online's,
    the online net being moved before every call."""
    vp, tp = loss.value_network_params, loss.target_value_network_params
    keys = [k for k, v in vp.items(True, True) if isinstance(v, torch.nn.Parameter)]
    steps = []
    for step in range(1, num_steps + 1):
        with torch.no_grad():
            for k in keys:
                vp.get(k).add_(1.0)
        updater.step()
        if all(torch.equal(vp.get(k), tp.get(k)) for k in keys):
            steps.append(step)
    return steps


@pytest.mark.parametrize("k", [1, 3, 10])
def test_hard_update_timing_against_torchrls(k):
    """TorchRL's HardUpdate(value_network_update_interval=k) copies after steps k+1, 2(k+1),
    ...; ours, every=k, after k, 2k, ...: every=k+1 is TorchRL's timing exactly."""
    n = 3 * (k + 1)
    _, loss = _setup()
    stock = _copy_steps(HardUpdate(loss, value_network_update_interval=k), loss, n)
    assert stock == list(range(k + 1, n + 1, k + 1))
    _, loss = _setup()
    assert _copy_steps(HardTargetUpdate(loss, every=k + 1), loss, n) == stock
    _, loss = _setup()
    assert _copy_steps(HardTargetUpdate(loss, every=k), loss, n) == list(range(k, n + 1, k))
    _, loss = _setup()
    assert _copy_steps(make_target_updater(loss, kind="hard", every=k), loss, n) == \
        list(range(k, n + 1, k))


def _bn_buffers(tensordict):
    return {k: v for k, v in tensordict.items(True, True)
            if k[-1] in ("running_mean", "running_var")}


def _move_online_buffers(loss):
    with torch.no_grad():
        for v in _bn_buffers(loss.value_network_params).values():
            v.add_(1.5)


@pytest.mark.parametrize("make_stock", [
    lambda loss: HardUpdate(loss, value_network_update_interval=0),
    lambda loss: SoftUpdate(loss, tau=0.5),
], ids=["HardUpdate", "SoftUpdate"])
def test_a_stock_updater_on_a_batchnorm_net_warns(make_stock):
    """TorchRL's updaters copy the parameters only: the target's BatchNorm statistics go stale;
    a loss from make_dqn_loss says so at its first forward, once."""
    net, loss = _setup()
    updater = make_stock(loss)
    with pytest.warns(TargetBufferSyncWarning, match="running_mean, running_var"):
        loss(_batch(3))
    with warnings.catch_warnings():
        warnings.simplefilter("error", TargetBufferSyncWarning)
        loss(_batch(3))  # once per loss
    # the trap itself: a full copy of the weights, none of the statistics
    _move_online_buffers(loss)
    updater.step()
    online, target = (_bn_buffers(loss.value_network_params),
                      _bn_buffers(loss.target_value_network_params))
    assert online and not any(torch.equal(online[k], target[k]) for k in online)


@pytest.mark.parametrize("make_ours,share", [
    (lambda loss: HardTargetUpdate(loss, every=1), 1.0),
    (lambda loss: SoftTargetUpdate(loss, tau=0.5), 0.5),
    (lambda loss: make_target_updater(loss, kind="hard", every=1), 1.0),
], ids=["HardTargetUpdate", "SoftTargetUpdate", "make_target_updater"])
@pytest.mark.parametrize("stock_loss", [False, True], ids=["make_dqn_loss", "DQNLoss"])
def test_our_updaters_sync_batchnorm_statistics_without_a_warning(make_ours, share,
                                                                  stock_loss):
    torch.manual_seed(0)
    net = SuctionNet("lite", heightmap_size=H, lite_width=4, lite_stride=2)
    actor = make_q_actor(net, action_spec=Categorical(H * H))
    loss = DQNLoss(actor, delay_value=True) if stock_loss else make_dqn_loss(actor)
    updater = make_ours(loss)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TargetBufferSyncWarning)
        loss(_batch(3))
    _move_online_buffers(loss)
    before = {k: v.clone() for k, v in _bn_buffers(loss.target_value_network_params).items()}
    updater.step()
    online, target = (_bn_buffers(loss.value_network_params),
                      _bn_buffers(loss.target_value_network_params))
    assert {k[-1] for k in online} == {"running_mean", "running_var"}
    for k in online:
        torch.testing.assert_close(target[k], torch.lerp(before[k], online[k], share))


def test_a_net_without_buffers_does_not_warn_with_a_stock_updater():
    loss = make_dqn_loss(make_q_actor(_ConstantMap(torch.zeros(H, H)),
                                      action_spec=Categorical(H * H)))
    HardUpdate(loss, value_network_update_interval=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TargetBufferSyncWarning)
        loss(_batch(2))


class _ConstantMap(torch.nn.Module):
    """A Q map that ignores its input: one learnable value per pixel (an exact oracle)."""

    def __init__(self, value):
        super().__init__()
        value = torch.as_tensor(value, dtype=torch.float32).reshape(1, 1, H, H)
        self.q = torch.nn.Parameter(value)

    def forward(self, color, depth):
        return self.q.expand(color.shape[0], 1, H, H)


def _dense_setup(value, *, gamma, weight=1.0):
    net = _ConstantMap(value)
    actor = make_q_actor(net, action_spec=Categorical(H * H))
    return net, make_dqn_loss(actor, gamma=gamma, dense_reward_weight=weight)


def test_dense_loss_is_dqn_loss_without_a_reward_map():
    torch.manual_seed(0)
    value = torch.rand(H, H)
    _, plain = _dense_setup(value, gamma=0.5, weight=1.0)
    plain_ref = make_dqn_loss(make_q_actor(_ConstantMap(value), action_spec=Categorical(H * H)))
    batch = _batch(3, reward=0.7)
    out, ref = plain(batch.clone()), plain_ref(batch.clone())
    assert type(plain).__name__ == "DenseRewardDQNLoss"
    assert "loss_dense" not in out.keys()
    assert float(out["loss"]) == pytest.approx(float(ref["loss"]), abs=1e-7)
    assert type(make_dqn_loss(make_q_actor(_ConstantMap(value), action_spec=Categorical(H * H)),
                              dense_reward_weight=0.0)).__name__ == "DQNLoss"


def test_dense_target_is_the_map_plus_the_executed_picks_bootstrap():
    """gamma 0.5, Q = c everywhere (target = online at start): Y = r + 0.5 c, so every pixel's
    dense target is R(a') + 0.5 c, computed here by hand."""
    c = 0.4
    net, loss = _dense_setup(torch.full((H, H), c), gamma=0.5, weight=2.0)
    batch = _batch(2, reward=0.3)
    rmap = torch.zeros(2, H, H)
    rmap[0, 3, 4], rmap[1, 7, 7] = 1.0, 0.5
    batch["reward_map"] = rmap
    out = loss(batch)
    expected = torch.nn.functional.smooth_l1_loss(
        torch.full((2, H * H), c), rmap.flatten(1) + 0.5 * c)
    assert float(out["loss_dense"]) == pytest.approx(float(expected), rel=1e-5)
    td_part = torch.nn.functional.smooth_l1_loss(torch.full((2,), c),
                                                 torch.full((2,), 0.3 + 0.5 * c))
    assert float(out["loss"]) == pytest.approx(float(td_part + 2.0 * expected), rel=1e-5)
    # a terminal transition bootstraps nothing: its pixels regress onto R(a') alone
    batch["next", "terminated"][:] = True
    batch["next", "done"][:] = True
    out = loss(batch)
    assert float(out["loss_dense"]) == pytest.approx(float(torch.nn.functional.smooth_l1_loss(
        torch.full((2, H * H), c), rmap.flatten(1))), rel=1e-5)


def test_dense_loss_reaches_every_pixel_and_is_zero_on_the_right_map():
    # gamma 0: the exact solution is Q = R; there the dense term vanishes
    rmap = torch.rand(H, H)
    net, loss = _dense_setup(rmap, gamma=0.0)
    batch = _batch(2, reward=0.0)
    batch["action"] = torch.tensor([0, 1])
    batch["next", "reward"] = rmap.flatten()[batch["action"]].reshape(2, 1)
    batch["reward_map"] = rmap.expand(2, H, H).clone()
    out = loss(batch)
    assert float(out["loss_dense"]) == pytest.approx(0.0, abs=1e-12)
    assert float(out["loss"]) == pytest.approx(0.0, abs=1e-12)
    # off the solution every pixel gets a gradient; the plain loss reaches only the executed ones
    net.q.data.zero_()
    loss(batch)["loss"].backward()
    assert bool((net.q.grad.flatten() != 0).all())
    net2, plain = _dense_setup(torch.zeros(H, H), gamma=0.0)
    plain(_batch(2))["loss"].backward()
    assert int((net2.q.grad.flatten() != 0).sum()) <= 2


@pytest.mark.parametrize("weight", [-1.0, float("nan"), float("inf")])
def test_dense_loss_refuses_a_bad_weight(weight):
    from csar_torchrl.objectives import DenseRewardDQNLoss

    actor = make_q_actor(_ConstantMap(torch.zeros(H, H)), action_spec=Categorical(H * H))
    with pytest.raises(ValueError, match="dense_reward_weight"):
        DenseRewardDQNLoss(actor, dense_reward_weight=weight)

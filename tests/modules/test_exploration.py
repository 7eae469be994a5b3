"""PixelEGreedyModule: local exploration next to the greedy pixel, uniform otherwise."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule

from csar_torchrl.modules import PixelEGreedyModule, SuctionNet, make_policies

H = W = 16
GREEDY = 5 * W + 11  # row 5, column 11


def _explore(module, n=4000, action=GREEDY, mask=None):
    td = TensorDict(action=torch.full((n,), action), batch_size=[n])
    if mask is not None:
        td["action_mask"] = mask.expand(n, H * W)
    with set_exploration_type(ExplorationType.RANDOM):
        return module(td)["action"]


def test_local_offsets_are_gaussian_around_the_greedy_pixel():
    torch.manual_seed(0)
    m = PixelEGreedyModule(Categorical(H * W), grid_shape=(H, W), eps_init=1.0, eps_end=1.0,
                           local_fraction=1.0, local_sigma=1.5)
    a = _explore(m, action=8 * W + 8)  # centre: no clamping
    dr, dc = (a // W - 8).float(), (a % W - 8).float()
    # rounded N(0, 1.5^2): variance 1.5^2 + 1/12; independent of the other axis
    for d in (dr, dc):
        assert abs(d.mean()) < 0.1
        assert abs(d.var() - (1.5 ** 2 + 1 / 12)) < 0.2
    assert abs(torch.corrcoef(torch.stack([dr, dc]))[0, 1]) < 0.05
    assert (a == 8 * W + 8).float().mean() > 0.05  # offset 0 in both axes is the commonest


def test_offsets_are_clamped_to_the_grid_per_axis():
    torch.manual_seed(0)
    m = PixelEGreedyModule(Categorical(H * W), grid_shape=(H, W), eps_init=1.0, eps_end=1.0,
                           local_fraction=1.0, local_sigma=6.0)
    a = _explore(m, action=3 * W)  # row 3, column 0
    assert a.min() >= 0 and a.max() < H * W
    # every offset of 0 or less clamps to column 0 (P(round(N(0, 36)) <= 0) = 0.53); a flat
    # index + offset would wrap them onto the far end of the row above instead
    assert 0.48 < ((a % W) == 0).float().mean() < 0.58
    assert ((a // W) == 0).float().mean() > 0.25  # rows: offsets <= -3 clamp to row 0


def test_fraction_splits_local_and_uniform_and_eps_keeps_greedy():
    torch.manual_seed(0)
    m = PixelEGreedyModule(Categorical(H * W), grid_shape=(H, W), eps_init=0.5, eps_end=0.5,
                           local_fraction=0.5, local_sigma=1.0)
    a = _explore(m, n=20000)
    far = ((a // W - 5).abs() > 5) | ((a % W - 11).abs() > 5)  # only uniform picks land far
    # uniform picks: eps * (1 - fraction) = 0.25, of which those farther than 5 cells
    far_share_of_uniform = 1 - (11 * 10) / (H * W)  # rows 0..10 x columns 6..15 are near
    assert math.isclose(far.float().mean().item(), 0.25 * far_share_of_uniform, abs_tol=0.02)
    kept = (a == GREEDY).float().mean().item()
    assert kept > 0.5  # 1 - eps, plus local picks with offset 0 and uniform hits


def test_greedy_mode_and_zero_fraction_match_egreedy():
    m = PixelEGreedyModule(Categorical(H * W), grid_shape=(H, W), eps_init=1.0, eps_end=1.0,
                           local_fraction=1.0)
    td = TensorDict(action=torch.full((50,), GREEDY), batch_size=[50])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert (m(td)["action"] == GREEDY).all()
    plain = EGreedyModule(Categorical(H * W), eps_init=1.0, eps_end=1.0)
    zero = PixelEGreedyModule(Categorical(H * W), grid_shape=(H, W), eps_init=1.0, eps_end=1.0,
                              local_fraction=0.0)
    torch.manual_seed(3)
    ref = _explore(plain, n=100)
    torch.manual_seed(3)
    assert torch.equal(_explore(zero, n=100), ref)
    assert set(zero.state_dict()) == set(plain.state_dict())  # checkpoints load either way


def test_forbidden_local_pixel_becomes_an_allowed_uniform_pick():
    torch.manual_seed(0)
    mask = torch.zeros(H * W, dtype=torch.bool)
    mask[200:210] = True  # the greedy pixel's neighbourhood is all forbidden
    m = PixelEGreedyModule(Categorical(H * W), grid_shape=(H, W), eps_init=1.0, eps_end=1.0,
                           local_fraction=1.0, local_sigma=1.0, action_mask_key="action_mask")
    a = _explore(m, n=500, mask=mask)
    assert mask[a].all()


@pytest.mark.parametrize("kwargs, match", [
    (dict(local_fraction=1.5), "local_fraction"),
    (dict(local_fraction=float("nan")), "local_fraction"),
    (dict(local_sigma=0.0), "local_sigma"),
    (dict(local_sigma=float("inf")), "local_sigma"),
    (dict(grid_shape=(8, 8)), "grid_shape"),
])
def test_bad_arguments_raise(kwargs, match):
    args = dict(grid_shape=(H, W), local_fraction=0.5)
    with pytest.raises(ValueError, match=match):
        PixelEGreedyModule(Categorical(H * W), **{**args, **kwargs})


def test_make_policies_builds_local_exploration_and_refuses_a_non_square_map():
    net = SuctionNet("lite", heightmap_size=16)
    _, _, explore = make_policies(net, action_spec=Categorical(256), local_fraction=0.5)
    assert isinstance(explore, PixelEGreedyModule) and explore.grid_shape == (16, 16)
    _, _, plain = make_policies(net, action_spec=Categorical(256))
    assert type(plain) is EGreedyModule
    with pytest.raises(ValueError, match="square"):
        make_policies(net, action_spec=Categorical(240), local_fraction=0.5)

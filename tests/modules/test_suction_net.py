import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, set_exploration_type

from csar_torchrl.modules import SuctionNet, make_policies, make_q_actor


def _obs(batch, size):
    color = torch.randint(0, 256, (*batch, 3, size, size), dtype=torch.uint8)
    depth = torch.rand(*batch, 1, size, size) * 0.05
    return color, depth


@pytest.mark.parametrize("stride", [1, 2, 4, 8])
def test_lite_q_map_shape(stride):
    net = SuctionNet("lite", heightmap_size=32, lite_width=4, lite_stride=stride)
    q = net(*_obs((2,), 32))
    assert q.shape == (2, 1, 32, 32)
    assert q.dtype == torch.float32
    # unbatched input gives an unbatched map
    assert net(*_obs((), 32)).shape == (1, 32, 32)


def test_paper_q_map_shape_224():
    net = SuctionNet("paper", heightmap_size=224).eval()
    assert net.zoom == 2.0
    with torch.no_grad():
        q = net(*_obs((1,), 224))
    assert q.shape == (1, 1, 224, 224)
    n_params = sum(p.numel() for p in net.parameters())
    assert 22_000_000 < n_params < 23_000_000  # two ResNet-18 trunks + head


def test_paper_non_square_and_batched_dims():
    net = SuctionNet("paper", heightmap_size=(32, 64)).eval()
    with torch.no_grad():
        q = net(torch.zeros(2, 2, 3, 32, 64, dtype=torch.uint8), torch.zeros(2, 2, 1, 32, 64))
    assert q.shape == (2, 2, 1, 32, 64)


def test_input_normalisation():
    net = SuctionNet("lite", heightmap_size=16)
    color = torch.full((1, 3, 16, 16), 255, dtype=torch.uint8)
    depth = torch.full((1, 1, 16, 16), 0.04)
    c, d = net._normalise(color, depth)
    expected = (1.0 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    torch.testing.assert_close(c[0, :, 0, 0], expected)
    assert d.shape == (1, 3, 16, 16)
    torch.testing.assert_close(d, torch.full_like(d, (0.04 - 0.01) / 0.03))
    # float colour in 0..1 equals uint8 / 255
    c2, _ = net._normalise(color.float() / 255, depth)
    torch.testing.assert_close(c, c2)


def test_bad_arguments_are_explained(tmp_path):
    with pytest.raises(ValueError, match="variant"):
        SuctionNet("resnet50")
    with pytest.raises(ValueError, match="only fit variant='paper'"):
        SuctionNet("lite", trunk_weights="x.pth")
    with pytest.raises(ValueError, match="does not exist"):
        SuctionNet("paper", heightmap_size=32, trunk_weights=tmp_path / "missing.pth")
    net = SuctionNet("lite", heightmap_size=16)
    with pytest.raises(ValueError, match="heightmap_size"):
        net(*_obs((1,), 32))


def test_trunk_weights_from_local_file(tmp_path):
    from torchvision.models import resnet18

    ref = resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)
    net = SuctionNet("paper", heightmap_size=32, trunk_weights=path)
    for trunk in (net.color_trunk, net.depth_trunk):
        torch.testing.assert_close(trunk[0].weight, ref.conv1.weight, rtol=0, atol=0)
        torch.testing.assert_close(trunk[7][1].conv2.weight, ref.layer4[1].conv2.weight,
                                   rtol=0, atol=0)
    torch.save({"foo": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="not a ResNet-18"):
        SuctionNet("paper", heightmap_size=32, trunk_weights=tmp_path / "bad.pth")


def test_q_actor_greedy_is_argmax_row_major():
    net = SuctionNet("lite", heightmap_size=16, lite_width=4).eval()
    actor = make_q_actor(net, action_spec=Categorical(256))
    color, depth = _obs((), 16)
    td = actor(TensorDict(color_heightmap=color, depth_heightmap=depth))
    with torch.no_grad():
        q = net(color, depth)[0]
    i, j = divmod(int(td["action"]), 16)
    assert q[i, j] == q.max()
    assert td["action_value"].shape == (256,)


def test_egreedy_anneals_and_mask_is_respected():
    torch.manual_seed(0)
    net = SuctionNet("lite", heightmap_size=16, lite_width=4).eval()
    _, _, egreedy = make_policies(net, action_spec=Categorical(256), eps_init=0.5, eps_end=0.1,
                                  annealing_num_steps=4)
    assert float(egreedy.eps) == pytest.approx(0.5)
    egreedy.step()
    assert float(egreedy.eps) == pytest.approx(0.4)
    for _ in range(10):
        egreedy.step()
    assert float(egreedy.eps) == pytest.approx(0.1)
    # eps = 1: every action random, and every one inside the mask
    greedy, policy, _ = make_policies(net, action_spec=Categorical(256), eps_init=1.0,
                                      eps_end=1.0, use_action_mask=True)
    mask = torch.zeros(256, dtype=torch.bool)
    mask[[3, 77, 200]] = True
    color, depth = _obs((), 16)
    seen = set()
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(25):
            td = TensorDict(color_heightmap=color, depth_heightmap=depth, action_mask=mask)
            seen.add(int(policy(td)["action"]))
    assert seen == {3, 77, 200}  # P(missing one of 3 in 25 uniform draws) < 1e-4
    # the greedy actor's argmax respects the mask too
    with torch.no_grad():
        td = greedy(TensorDict(color_heightmap=color, depth_heightmap=depth, action_mask=mask))
    assert int(td["action"]) in {3, 77, 200}


def test_make_q_actor_rejects_onehot():
    from torchrl.data import OneHot

    with pytest.raises(ValueError, match="Categorical"):
        make_q_actor(SuctionNet("lite", heightmap_size=16), action_spec=OneHot(256))


def _square_tops(n, size, g):
    """Square tops of 7-11 pixels and the target a 13 mm-rim cup would earn on them: 1 at
    least two pixels inside the top, 0 nearer its edge and off it."""
    depth, target = torch.zeros(n, 1, size, size), torch.zeros(n, 1, size, size)
    for k in range(n):
        w = int(torch.randint(7, 12, (1,), generator=g))
        i, j = torch.randint(2, size - w - 2, (2,), generator=g).tolist()
        depth[k, 0, i:i + w, j:j + w] = 0.04
        target[k, 0, i + 2:i + w - 2, j + 2:j + w - 2] = 1.0
    return torch.full((n, 3, size, size), 128, dtype=torch.uint8), depth, target


def test_refinement_starts_as_the_coarse_map_and_learns_pixel_sharp_edges():
    torch.manual_seed(0)
    coarse = SuctionNet("lite", heightmap_size=32, lite_width=4, lite_stride=4).eval()
    torch.manual_seed(0)
    refined = SuctionNet("lite", heightmap_size=32, lite_width=4, lite_stride=4,
                         refine_width=8).eval()
    obs = _obs((3,), 32)
    torch.testing.assert_close(refined(*obs), coarse(*obs))  # zero residual at the start
    with pytest.raises(ValueError, match="refine_width"):
        SuctionNet("lite", heightmap_size=32, refine_width=-1)

    def fit(net):  # the same data and optimiser for both nets
        net.train()
        opt, g = torch.optim.Adam(net.parameters(), lr=3e-3), torch.Generator().manual_seed(0)
        for _ in range(150):
            c, d, y = _square_tops(8, 32, g)
            loss = ((net(c, d) - y) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        c, d, y = _square_tops(32, 32, torch.Generator().manual_seed(1))
        with torch.no_grad():
            q = net(c, d)
        return float(((q - y) ** 2).mean()), float((q[y == 1] < 0.5).float().mean())

    coarse_loss, coarse_missed = fit(coarse)
    refined_loss, refined_missed = fit(refined)
    # a stride-4 map cannot drop within two pixels of an edge and stay high inside
    assert refined_loss < 0.25 * coarse_loss
    assert refined_missed < 0.05 < coarse_missed

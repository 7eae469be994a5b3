"""D4Average: exactly equivariant, and the mean of the 8 transformed-back views."""

import pytest
import torch

from csar_torchrl.modules import D4Average, SuctionNet


def _views(x):
    out = []
    for flip in (False, True):
        for k in range(4):
            y = x.flip(-1) if flip else x
            out.append((k, flip, torch.rot90(y, k, (-2, -1))))
    return out


def _net():
    torch.manual_seed(0)
    net = SuctionNet("lite", heightmap_size=12, lite_width=4, lite_stride=2)
    with torch.no_grad():  # BatchNorm statistics away from their init
        net.train()(torch.randint(0, 256, (4, 3, 12, 12), dtype=torch.uint8),
                    torch.rand(4, 1, 12, 12) * 0.05)
    return net.eval()


def test_d4_average_is_exactly_equivariant_and_the_mean_of_the_views():
    net = _net()
    avg = D4Average(net).eval()
    color = torch.randint(0, 256, (2, 3, 12, 12), dtype=torch.uint8)
    depth = torch.rand(2, 1, 12, 12) * 0.05
    with torch.no_grad():
        q = avg(color, depth)
        # the plain net is not equivariant (else the average would change nothing)
        q_net = net(color, depth)
        assert not torch.allclose(q, q_net, atol=1e-4)
        for (k, flip, c), (_, _, d) in zip(_views(color), _views(depth), strict=True):
            q_g = avg(c, d)
            expected = torch.rot90(q.flip(-1) if flip else q, k, (-2, -1))
            torch.testing.assert_close(q_g, expected, atol=1e-5, rtol=1e-5)
        # by hand: turn each view's Q-map back and average
        manual = torch.zeros_like(q)
        for (k, flip, c), (_, _, d) in zip(_views(color), _views(depth), strict=True):
            back = torch.rot90(net(c, d), -k, (-2, -1))
            manual += back.flip(-1) if flip else back
        torch.testing.assert_close(q, manual / 8, atol=1e-5, rtol=1e-5)


def test_d4_average_keeps_batch_shape_and_refuses_non_square_maps():
    avg = D4Average(_net())
    color = torch.randint(0, 256, (3, 3, 12, 12), dtype=torch.uint8)
    assert avg(color, torch.rand(3, 1, 12, 12)).shape == (3, 1, 12, 12)
    assert avg(color[0], torch.rand(1, 12, 12)).shape == (1, 12, 12)
    with pytest.raises(ValueError, match="square"):
        avg(torch.zeros(1, 3, 12, 10), torch.zeros(1, 1, 12, 10))

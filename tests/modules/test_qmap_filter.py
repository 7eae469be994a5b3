"""QMapFilter: the k x k minimum / mean of a Q map, against a loop written with numpy."""

import numpy as np
import pytest
import torch

from csar_torchrl.modules import QMapFilter, SealFilter


class _Fixed(torch.nn.Module):
    def __init__(self, q):
        super().__init__()
        self.q = q

    def forward(self, color, depth):
        return self.q


def _numpy_filter(q, k, mode):
    """Edge-replicated k x k window, one pixel at a time (independent of the pooling code)."""
    pad = k // 2
    padded = np.pad(q, pad, mode="edge")
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            window = padded[i:i + k, j:j + k]
            out[i, j] = window.min() if mode == "min" else window.mean()
    return out


@pytest.mark.parametrize("mode", ["min", "mean"])
@pytest.mark.parametrize("k", [1, 3, 5])
def test_filter_matches_a_pixel_loop_and_keeps_the_shape(mode, k):
    torch.manual_seed(0)
    q = torch.randn(2, 1, 9, 9)
    out = QMapFilter(_Fixed(q), kernel=k, mode=mode)(torch.zeros(2, 3, 9, 9),
                                                    torch.zeros(2, 1, 9, 9))
    assert out.shape == q.shape
    for b in range(2):
        np.testing.assert_allclose(out[b, 0].numpy(), _numpy_filter(q[b, 0].numpy(), k, mode),
                                   rtol=1e-5, atol=1e-6)


def test_min_filter_prefers_the_middle_of_a_plateau_to_a_lone_peak():
    q = torch.zeros(1, 1, 9, 9)
    q[..., 2:7, 1:4] = 1.0        # a 5x3 top: its middle column is (4, 2)
    q[..., 1, 7] = 3.0            # a single noisy spike
    net = QMapFilter(_Fixed(q), kernel=3, mode="min")
    index = int(net(torch.zeros(1, 3, 9, 9), torch.zeros(1, 1, 9, 9)).flatten().argmax())
    assert divmod(index, 9)[1] == 2 and 3 <= divmod(index, 9)[0] <= 5
    assert int(q.flatten().argmax()) == 1 * 9 + 7   # the unfiltered argmax is the spike


@pytest.mark.parametrize("kernel,mode,match", [(2, "min", "odd integer"), (0, "min", "odd"),
                                               (True, "min", "odd"), (3, "max", "mode")])
def test_bad_arguments_are_refused(kernel, mode, match):
    with pytest.raises(ValueError, match=match):
        QMapFilter(_Fixed(torch.zeros(1, 1, 3, 3)), kernel=kernel, mode=mode)


# --- SealFilter: the net's choice among the cells where the cup has room --------------------

RES = 0.007  # metres per cell, the default cell's 0.448 m / 64


def _rectangle_room(shape, rows, cols, res):
    """Exact room of every cell centre on a rectangular top (metres to its nearest edge; 0 off
    it): geometry, independent of the distance transform the filter uses."""
    i, j = np.mgrid[:shape[0], :shape[1]].astype(float)
    (r0, r1), (c0, c1) = rows, cols  # the top spans [r0, r1) x [c0, c1) in cell units
    room = np.minimum.reduce([i + 0.5 - r0, r1 - (i + 0.5), j + 0.5 - c0, c1 - (j + 0.5)])
    return np.clip(room, 0.0, None) * res


def _two_tops():
    """A wide top (11 x 13 cells) and a narrow step (3 cells wide), both flat, on a 32 x 32 map."""
    depth = torch.zeros(1, 1, 32, 32)
    depth[..., 3:14, 3:16] = 0.04
    depth[..., 20:23, 5:28] = 0.06
    return depth


@pytest.mark.parametrize("rim,margin", [(0.010, 0.0), (0.013, 0.0), (0.013, 0.004)])
def test_seal_filter_keeps_only_cells_whose_true_room_fits_the_rim(rim, margin):
    depth = _two_tops()
    torch.manual_seed(1)
    q = torch.randn(1, 1, 32, 32)
    q[..., 21, 10] = 5.0            # the net's favourite: the middle of the narrow step
    net = SealFilter(_Fixed(q), rim_radius=rim, heightmap_resolution=RES, margin=margin)
    out = net(torch.zeros(1, 3, 32, 32), depth)[0, 0]
    kept = out > q.min() - 0.5
    true_room = np.maximum(_rectangle_room((32, 32), (3, 14), (3, 16), RES),
                           _rectangle_room((32, 32), (20, 23), (5, 28), RES))
    assert kept.any()
    assert (true_room[kept.numpy()] >= rim + margin).all()  # never a rim over an edge
    assert torch.equal(out[kept], q[0, 0][kept])            # kept cells keep their values
    i, j = divmod(int(out.flatten().argmax()), 32)
    assert 3 <= i < 14 and 3 <= j < 16                       # the narrow step is vetoed
    assert out.flatten().argmax() == torch.where(kept, q[0, 0], -torch.inf).flatten().argmax()


def test_seal_filter_without_room_keeps_the_roomiest_cells_and_without_tops_the_map():
    depth = torch.zeros(1, 1, 16, 16)
    depth[..., 4:9, 4:9] = 0.03     # a 5 x 5 top: ~2 cells of room at its centre, < 0.05 m
    q = torch.randn(1, 1, 16, 16)
    net = SealFilter(_Fixed(q), rim_radius=0.05, heightmap_resolution=RES)
    kept = net(torch.zeros(1, 3, 16, 16), depth)[0, 0] > q.min() - 0.5
    room = net.room(depth)[0, 0]
    assert kept.any() and torch.equal(kept, room == room.max())  # the heuristic's cells
    table = torch.zeros(1, 1, 16, 16)
    assert torch.equal(net(torch.zeros(1, 3, 16, 16), table), q)  # nothing flat: unchanged


def test_seal_filter_treats_non_finite_depth_as_no_room_and_batches():
    depth = _two_tops().repeat(2, 1, 1, 1)
    depth[1, 0, 6:9, 6:9] = float("nan")   # missing depth in the middle of the wide top
    depth[1, 0, 10, 10] = float("inf")
    q = torch.zeros(2, 1, 32, 32)
    net = SealFilter(_Fixed(q), rim_radius=0.010, heightmap_resolution=RES)
    room = net.room(depth)
    assert torch.isfinite(room).all() and (room >= 0).all()
    assert room[1, 0, 7, 7] == 0 and room[0, 0, 7, 7] > 0.010
    assert net(torch.zeros(2, 3, 32, 32), depth).shape == q.shape


@pytest.mark.parametrize("kwargs,match", [
    ({"rim_radius": float("nan")}, "finite"), ({"rim_radius": float("inf")}, "finite"),
    ({"rim_radius": 0.0}, "> 0"), ({"heightmap_resolution": -0.007}, "> 0"),
    ({"margin": -0.001}, "margin >= 0"), ({"margin": True}, "finite"),
    ({"rim_radius": "13mm"}, "finite"), ({"flatness_tolerance": 1e300 * 1e300}, "finite"),
])
def test_seal_filter_refuses_bad_sizes(kwargs, match):
    args = {"rim_radius": 0.013, "heightmap_resolution": RES, **kwargs}
    with pytest.raises(ValueError, match=match):
        SealFilter(_Fixed(torch.zeros(1, 1, 3, 3)), **args)

"""QMapFilter: the k x k minimum / mean of a Q map, against a loop written with numpy."""

import numpy as np
import pytest
import torch

from csar_torchrl.modules import QMapFilter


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

"""The depth-only heuristic baseline on synthetic heightmaps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from csar_torchrl.modules import DepthHeuristicPolicy, flat_top_centre


def _disc(h, cy, cx, r, z, depth):
    yy, xx = np.mgrid[:h, :h]
    depth[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = z


def test_picks_the_centre_of_the_largest_flat_top_not_the_highest_object():
    d = np.zeros((64, 64), np.float32)
    _disc(64, 12, 12, 4, 0.07, d)     # tall, small
    _disc(64, 40, 44, 10, 0.03, d)    # low, large: most room for the cup
    i, j = flat_top_centre(d)
    assert abs(i - 40) <= 1 and abs(j - 44) <= 1


def test_a_step_splits_a_block_into_two_tops_and_noise_does_not_matter():
    rng = np.random.default_rng(0)
    d = np.zeros((48, 48), np.float32)
    d[10:30, 8:20] = 0.06    # tall half: 20 x 12 cells
    d[10:30, 20:40] = 0.03   # low half:  20 x 20 cells, the larger flat top
    d += rng.normal(0, 0.0008, d.shape).astype(np.float32)  # Kinect-like noise
    d[rng.random(d.shape) < 0.02] = 0.0                      # missing pixels
    i, j = flat_top_centre(np.clip(d, 0, None)[None])
    assert 16 <= i <= 23 and 26 <= j <= 33  # inside the low half, away from its edges and step


def test_empty_heightmap_gives_the_centre_and_no_flat_top_gives_the_highest_point():
    assert flat_top_centre(np.zeros((16, 16), np.float32)) == (8, 8)
    d = np.zeros((16, 16), np.float32)
    d[3, 5] = 0.05  # one noise cell: filtered away, the heightmap counts as empty
    assert flat_top_centre(d) == (8, 8)
    yy, xx = np.mgrid[:16, :16]
    pyramid = 0.06 - 0.01 * np.maximum(abs(yy - 4), abs(xx - 10))  # 1 cm per cell: never flat
    i, j = flat_top_centre(np.clip(pyramid, 0, None).astype(np.float32))
    assert abs(i - 4) <= 1 and abs(j - 10) <= 1


def test_module_keys_and_batched_input():
    d = torch.zeros(2, 1, 32, 32)
    d[0, 0, 4:12, 4:12] = 0.05
    d[1, 0, 20:30, 18:28] = 0.04
    pol = DepthHeuristicPolicy()
    assert pol.in_keys == ["depth_heightmap"] and pol.out_keys == ["action", "action_value"]
    td = pol(TensorDict(depth_heightmap=d, batch_size=[2]))
    a = td["action"]
    assert a.shape == (2,) and a.dtype == torch.int64
    rows, cols = (a // 32).tolist(), (a % 32).tolist()
    assert 7 <= rows[0] <= 8 and 7 <= cols[0] <= 8
    assert 24 <= rows[1] <= 25 and 22 <= cols[1] <= 23


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match=r"\[\*B, 1, H, W\]"):
        DepthHeuristicPolicy()(TensorDict(depth_heightmap=torch.zeros(3, 8, 8)))
    with pytest.raises(ValueError, match="flatness_tolerance > 0"):
        DepthHeuristicPolicy(flatness_tolerance=0.0)

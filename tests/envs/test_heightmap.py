"""Heightmap grid, conversions and RGB-D projection (pure NumPy, synthetic images)."""

import numpy as np
import pytest

from csar_torchrl.envs.camera import PinholeCamera
from csar_torchrl.envs.heightmap import (
    Workspace,
    check_camera_sees_workspace,
    fill_holes,
    project_to_heightmap,
)


def _paper_ws():
    return Workspace.centered((0.45, 0.0), size=0.448, resolution=0.002)


def test_workspace_shape_and_conversions():
    ws = _paper_ws()
    assert ws.shape == (224, 224)
    i, j = np.array([0, 10, 223]), np.array([5, 100, 223])
    pts = ws.pixel_to_world(i, j, 0.03)
    assert pts.shape == (3, 3)
    np.testing.assert_allclose(pts[:, 2], 0.03)
    ii, jj = ws.world_to_pixel(pts[:, 0], pts[:, 1])
    np.testing.assert_array_equal(ii, i)
    np.testing.assert_array_equal(jj, j)
    # row i runs along +y, column j along +x
    assert pts[1, 0] > pts[0, 0] and pts[1, 1] > pts[0, 1]
    assert ws.index_to_pixel(3 * 224 + 7) == (3, 7)


def test_workspace_validation_errors():
    with pytest.raises(ValueError, match="whole number"):
        Workspace.centered((0.45, 0.0), size=0.448, resolution=0.003)
    with pytest.raises(ValueError, match="min < max"):
        Workspace(((0.5, 0.4), (0, 0.1), (0, 0.3)), 0.01)
    with pytest.raises(ValueError, match="does not match the workspace"):
        _paper_ws().check_size(64)
    with pytest.raises(ValueError, match=r"outside \[0, 50176\)"):
        _paper_ws().index_to_pixel(224 * 224)


def _synthetic_rgbd(cam, box_center, box_half, box_height):
    """Ray-cast a table (z=0) with one axis-aligned box into the camera (exact depth)."""
    k = cam.intrinsics
    v, u = np.indices((k.height, k.width), dtype=np.float64)
    rays_c = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1)
    t = cam.pose.matrix
    rays_w = rays_c @ t[:3, :3].T
    origin = t[:3, 3]
    depth = np.full(u.shape, np.inf)
    color = np.zeros(u.shape + (3,), np.uint8)
    color[:] = (100, 100, 100)
    # table plane z = 0: camera z scale factor s with origin + s * ray on the plane
    s_table = -origin[2] / rays_w[..., 2]
    depth = np.where(s_table > 0, s_table, depth)
    # box top face z = box_height
    s_top = (box_height - origin[2]) / rays_w[..., 2]
    hit = origin[:2] + s_top[..., None] * rays_w[..., :2]
    inside = np.all(np.abs(hit - np.asarray(box_center)) <= box_half, axis=-1)
    top = inside & (s_top > 0) & (s_top < depth)
    depth = np.where(top, s_top, depth)
    color[top] = (200, 30, 30)
    return color, depth.astype(np.float32)


def test_pinhole_projection_known_box():
    ws = _paper_ws()
    cam = PinholeCamera.top_down(center=ws.center, height=0.6)
    color, depth = _synthetic_rgbd(cam, (0.40, 0.05), 0.025, 0.05)
    c, d = project_to_heightmap(color, depth, cam, ws)
    assert c.shape == (3, 224, 224) and c.dtype == np.uint8
    assert d.shape == (1, 224, 224) and d.dtype == np.float32
    assert np.isfinite(d).all()
    i, j = ws.world_to_pixel(0.40, 0.05)
    assert abs(d[0, i, j] - 0.05) < 0.002
    assert tuple(c[:, i, j]) == (200, 30, 30)
    # the box's footprint (5 cm = 25 px) and nothing else is high
    high = d[0] > 0.04
    ii, jj = np.nonzero(high)
    # the 5 cm top covers cells 74..98 in x and 125..149 in y (edge cells partly covered)
    assert (jj.min(), jj.max(), ii.min(), ii.max()) == (74, 98, 125, 149)
    assert high.sum() == 25 * 25
    far_i, far_j = ws.world_to_pixel(0.60, -0.15)
    assert abs(d[0, far_i, far_j]) < 0.002


def test_invalid_depth_never_nan_and_holes_filled():
    ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
    cam = PinholeCamera.top_down(center=ws.center, height=0.6)
    color, depth = _synthetic_rgbd(cam, (0.45, 0.0), 0.03, 0.04)
    depth[::7, ::5] = 0.0
    depth[100:120, 300:340] = np.nan
    c, d = project_to_heightmap(color, depth, cam, ws)
    assert np.isfinite(d).all() and d.min() >= 0.0
    i, j = ws.world_to_pixel(0.45, 0.0)
    assert abs(d[0, i, j] - 0.04) < 0.002


def test_fill_holes_closes_gaps_without_growing_objects():
    d = np.zeros((1, 9, 9), np.float32)
    d[0, :, 5:] = 0.05  # an object on the right
    c = np.zeros((3, 9, 9), np.uint8)
    c[:, :, 5:] = 200
    valid = np.ones((9, 9), bool)
    valid[4, 7] = False  # a sampling gap inside the object's top
    valid[2:7, 3:5] = False  # an occlusion shadow next to the object
    c2, d2 = fill_holes(c, d, valid)
    assert d2[0, 4, 7] == np.float32(0.05) and c2[0, 4, 7] == 200
    assert np.all(d2[0, 2:7, 3:5] == 0.0)  # filled from the table side, object not grown
    c3, d3 = fill_holes(c, d, np.zeros((9, 9), bool))
    assert np.all(d3 == 0) and np.all(c3 == 0)


def test_camera_must_see_workspace():
    ws = _paper_ws()
    check_camera_sees_workspace(PinholeCamera.top_down(center=ws.center, height=0.6), ws)
    with pytest.raises(ValueError, match="cannot see the whole workspace"):
        check_camera_sees_workspace(PinholeCamera.top_down(center=ws.center, height=0.25), ws)
    with pytest.raises(ValueError, match="cannot see the whole workspace"):
        check_camera_sees_workspace(PinholeCamera.top_down(center=(1.5, 0.0), height=0.6), ws)

"""PyBullet world pieces: the UR5 URDF, object sets, and the two heightmap paths."""

import math

import numpy as np
import pybullet as p
import pytest
from pybullet_utils import bullet_client

from csar_torchrl.envs import SimUR5Env
from csar_torchrl.envs.objects import (
    make_object_specs,
    max_footprint_radius,
    parse_object_set,
    top_centres,
    top_inradius,
)
from csar_torchrl.envs.rewards import GradedReward
from csar_torchrl.envs.sim import ur5_urdf

from .sim_configs import SMALL


def test_shipped_urdf_matches_dh_kinematics():
    assert ur5_urdf.URDF_PATH.read_text() == ur5_urdf.urdf_text()
    c = bullet_client.BulletClient(p.DIRECT)
    try:
        robot = c.loadURDF(str(ur5_urdf.URDF_PATH), useFixedBase=True)
        names = [c.getJointInfo(robot, k)[1].decode() for k in range(c.getNumJoints(robot))]
        assert names[:6] == list(ur5_urdf.JOINT_NAMES) and names[-1] == "tool_tip_joint"
        for k in range(6):
            info = c.getJointInfo(robot, k)
            assert (info[8], info[9]) == pytest.approx(ur5_urdf.JOINT_LIMITS[k])
        masses = [c.getDynamicsInfo(robot, k)[0] for k in range(6)]
        assert masses == pytest.approx(ur5_urdf.LINK_MASSES)
        rng = np.random.default_rng(0)
        for _ in range(5):
            q = rng.uniform(-math.pi, math.pi, 6)
            for k in range(6):
                c.resetJointState(robot, k, q[k])
            pos, orn = c.getLinkState(robot, 7, computeForwardKinematics=True)[4:6]
            t = ur5_urdf.dh_forward_kinematics(q)
            np.testing.assert_allclose(pos, t[:3, 3], atol=1e-5)
            np.testing.assert_allclose(
                np.reshape(c.getMatrixFromQuaternion(orn), (3, 3)), t[:3, :3], atol=1e-5
            )
    finally:
        c.disconnect()


def test_object_sets():
    rng = np.random.default_rng(1)
    cubes = make_object_specs("cubes", 3, rng, size=0.065)
    assert all(s.height == pytest.approx(0.065) for s in cubes)
    cyl = make_object_specs("cylinders", 5, rng)
    assert all(s.parts[0].kind == "cylinder" for s in cyl)
    novel = make_object_specs("novel", 8, rng)
    assert len({round(s.height, 3) for s in novel}) >= 6  # different heights
    unseen = make_object_specs("unseen", 6, rng)
    assert {s.meta["kind"] for s in unseen} == {"cross", "t_shape"}
    trained_on = {s.meta.get("kind") for s in make_object_specs("mixed", 60, rng)}
    assert not trained_on & {"cross", "t_shape"}  # no set trained on contains them
    with pytest.raises(ValueError, match="Unknown object set 'spheres'"):
        make_object_specs("spheres", 3, rng)


def _kind(spec):
    return spec.meta.get("kind") or spec.name.split("_")[0]


def test_object_set_compositions():
    # "mixed" is the composition cubes + cylinders + novel, draw for draw
    for n in (1, 10, 23):
        a = make_object_specs("mixed", n, np.random.default_rng(4))
        b = make_object_specs("cubes+cylinders+novel", n, np.random.default_rng(4))
        assert a == b and [s.name for s in a] == [s.name for s in b]
    specs = make_object_specs("cubes+cylinders+l_shape+stepped", 10, np.random.default_rng(0))
    assert [_kind(s) for s in specs] == ["cube", "cylinder", "l_shape", "stepped"] * 2 + [
        "cube", "cylinder"]
    assert len({s.name for s in specs}) == 10  # names stay unique
    # a kind member draws the shape its set draws (same generator, same footprint scale)
    stepped = make_object_specs("stepped", 3, np.random.default_rng(2), footprint_scale=1.5)
    assert all(_kind(s) == "stepped" for s in stepped)
    assert max(s.footprint_radius for s in stepped) <= max_footprint_radius(
        "stepped", footprint_scale=1.5) == max_footprint_radius("novel", footprint_scale=1.5)
    assert max_footprint_radius("cubes+cross", size=0.05) == max(
        max_footprint_radius("cubes", size=0.05), max_footprint_radius("unseen"))
    assert parse_object_set("novel+t_shape") == ("novel", "t_shape")
    for bad in ("cubes+spheres", "cubes+", "", "Cubes"):
        with pytest.raises(ValueError, match="Unknown object set"):
            make_object_specs(bad, 3, np.random.default_rng(0))


def _known_scene(env):
    """One cube (yaw 0) at (0.40, 0.05), the others parked outside the workspace."""
    world = env.backend.world
    body, *others = world.object_ids
    world.place_object(body, 0.40, 0.05, 0.0)
    for k, other in enumerate(others):
        world.place_object(other, 2.0 + 0.2 * k, 2.0, 0.0)
    return body


def test_known_scene_heightmaps_paper_config():
    env = SimUR5Env()  # the paper: 224 x 224 at 0.002 m/px, 640x480 pinhole
    try:
        env.reset()
        _known_scene(env)
        ws = env.workspace
        world = env.backend.world
        c_pin, d_pin = world.pinhole_heightmaps(env.backend.pinhole_camera)
        c_ort, d_ort = world.orthographic_heightmaps()
        i, j = ws.world_to_pixel(0.40, 0.05)
        for c, d in ((c_pin, d_pin), (c_ort, d_ort)):
            assert d.shape == (1, 224, 224) and d.dtype == np.float32 and np.isfinite(d).all()
            assert c.shape == (3, 224, 224) and c.dtype == np.uint8
            top = d[0, i - 10 : i + 11, j - 10 : j + 11]
            assert np.all(np.abs(top - 0.05) < 0.002)
            high = d[0] > 0.025
            ii, jj = np.nonzero(high)
            assert abs(ii.min() - (i - 12.5)) <= 1.5 and abs(ii.max() - (i + 12.5)) <= 1.5
            assert abs(jj.min() - (j - 12.5)) <= 1.5 and abs(jj.max() - (j + 12.5)) <= 1.5
            far_i, far_j = ws.world_to_pixel(0.60, -0.15)
            assert d[0, far_i, far_j] < 0.002
        # the two paths agree everywhere but on the cube's one-pixel rim
        assert (np.abs(d_pin - d_ort) < 0.003).mean() > 0.995
        assert np.abs(c_pin[:, i, j].astype(int) - c_ort[:, i, j].astype(int)).max() < 40
    finally:
        env.close()


@pytest.mark.parametrize("object_set", ["cylinders", "novel", "unseen"])
def test_other_object_sets_render_flat_tops(object_set):
    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
                    motion="kinematic", object_set=object_set, num_objects=6)
    try:
        env.reset()
        world = env.backend.world
        d = env.backend.observe().depth[0]
        assert env.backend.object_count() == 6
        heights = []
        for body in world.object_ids:
            spec = world.object_specs[body]
            pos = world.object_position(body)
            assert pos[2] == pytest.approx(spec.height / 2, abs=2e-3)  # resting flat
            heights.append(spec.height)
            if spec.parts[0].kind in ("cylinder", "prism") and len(spec.parts) == 1:
                i, j = env.workspace.world_to_pixel(pos[0], pos[1])
                assert d[i, j] == pytest.approx(spec.height, abs=0.002)
        assert max(heights) - min(heights) > 0.005
    finally:
        env.close()


def test_transparent_table_compositing_gives_the_same_frames():
    """Frames are rendered with a transparent table and composited with a table-only frame;
    this must equal rendering the table in every frame."""
    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, motion="kinematic", seed=4)
    try:
        env.reset()
        world = env.backend.world
        cam = env.backend.pinhole_camera
        assert not world.table_visual
        composite = (world.render_pinhole(cam), world.orthographic_heightmaps())
        world.client.changeVisualShape(world.table_id, -1, rgbaColor=(0.45, 0.45, 0.45, 1.0))
        world.table_visual = True
        drawn = (world.render_pinhole(cam), world.orthographic_heightmaps())
        (rgb_a, depth_a), (c_a, h_a) = composite
        (rgb_b, depth_b), (c_b, h_b) = drawn
        # identical but for a few silhouette pixels where an object's side meets the table
        assert (rgb_a != rgb_b).any(axis=-1).mean() < 1e-4
        assert (np.abs(depth_a - depth_b) > 1e-4).mean() < 1e-4
        np.testing.assert_array_equal(c_a, c_b)
        np.testing.assert_allclose(h_a, h_b, atol=1e-5)
    finally:
        env.close()


def _spec_of_kind(kind, seed=0):
    return next(s for s in make_object_specs("novel", 8, np.random.default_rng(seed))
                if s.meta["kind"] == kind)


def test_top_centres_match_the_shapes_geometry():
    """Analytic centres of the largest disc on each flat top (independent of the rasteriser)."""
    cube = make_object_specs("cubes", 1, np.random.default_rng(0), size=0.05)[0]
    np.testing.assert_allclose(top_centres(cube), [[0.0, 0.0]], atol=5e-4)
    for seed in range(3):
        stepped = _spec_of_kind("stepped", seed)
        lx = 4 * stepped.parts[0].half_extents[0]  # two steps of lx / 2
        got = sorted(map(tuple, top_centres(stepped)))
        np.testing.assert_allclose(got, [(-lx / 4, 0.0), (lx / 4, 0.0)], atol=7e-4)
        ell = _spec_of_kind("l_shape", seed)
        w, a = 2 * ell.parts[0].half_extents[0], 2 * ell.parts[0].half_extents[1]
        # the corner square's disc slides towards the reflex corner until it touches it:
        # w/2 + d = sqrt(2) (w/2 - d)  ->  d = w/2 (sqrt2 - 1) / (sqrt2 + 1)
        d = w / 2 * (math.sqrt(2) - 1) / (math.sqrt(2) + 1)
        c = -a / 2 + w / 2 + d
        np.testing.assert_allclose(top_centres(ell), [[c, c]], atol=7e-4)
        assert top_inradius(ell) == pytest.approx(w / 2 + d, abs=7e-4)
        cross = make_object_specs("unseen", 1, np.random.default_rng(seed))[0]
        w = 2 * cross.parts[0].half_extents[1]
        np.testing.assert_allclose(top_centres(cross), [[0.0, 0.0]], atol=7e-4)
        # the disc at the crossing touches the four inner corners, w/2 * sqrt(2) away
        assert top_inradius(cross) == pytest.approx(w / math.sqrt(2), abs=7e-4)


def test_graded_reward_is_measured_to_the_top_a_stepped_block_offers():
    """The stepped block's bounding-box centre is its step edge: picking the middle of the tall
    step is the best pick there is, and earns the top reward band."""
    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
                    motion="kinematic", object_set="novel", num_objects=4)
    try:
        env.reset()
        world = env.backend.world
        (body,) = [b for b in world.object_ids if world.object_specs[b].meta["kind"] == "stepped"]
        for k, other in enumerate(b for b in world.object_ids if b != body):
            world.place_object(other, 2.0 + 0.2 * k, 2.0, 0.0)
        yaw = 0.7
        world.place_object(body, 0.45, 0.0, yaw)
        lx = 4 * world.object_specs[body].parts[0].half_extents[0]
        x, y = 0.45 - lx / 4 * math.cos(yaw), -lx / 4 * math.sin(yaw)  # the tall step's middle
        ws = env.workspace
        i, j = ws.world_to_pixel(x, y)
        z = float(env.backend.observe().depth[0, i, j])
        out = env.backend.pick((int(i), int(j)), np.array([x, y, ws.table_z + z]))
        assert out.success, out.info
        assert out.distance < 1e-3  # it was lx / 4 (~14 mm: reward 100) to the box centre
        assert GradedReward()(out.success, out.distance) == 2000.0
    finally:
        env.close()


def test_sealable_bodies_name_the_object_sealable_cells_finds():
    from csar_torchrl.envs.sim.suction import SealCheck

    env = SimUR5Env(**dict(SMALL, object_set="mixed", num_objects=8), seed=5)
    try:
        env.reset()
        world, seal = env.backend.world, SealCheck()
        kw = dict(rim_radius=seal.rim_radius, flatness_tolerance=seal.flatness_tolerance,
                  rim_points=seal.rim_points)
        bodies = world.sealable_bodies(**kw)
        ok = world.sealable_cells(**kw)
        assert bodies.shape == ok.shape == (64, 64) and bodies.dtype == np.int64
        assert np.array_equal(bodies >= 0, ok) and ok.any()
        assert set(np.unique(bodies[ok]).tolist()) <= set(world.object_ids)
        only = world.object_ids[0]  # restricting the objects restricts the cells
        assert np.array_equal(world.sealable_bodies(**kw, object_ids=[only]) >= 0,
                              bodies == only)
    finally:
        env.close()


def test_top_edge_distance_against_ray_cast_seals_of_wider_cups():
    """The rim's play on a top (rasterised from the object's shape) against an oracle that
    never reads the shape: PyBullet rays. A cup ``extra`` wider than the sim's seals on a
    cell exactly where the play left to the sim's rim there is at least ``extra``."""
    from csar_torchrl.envs.sim.suction import SealCheck

    env = SimUR5Env(**dict(SMALL, object_set="mixed", num_objects=10), seed=2)
    try:
        env.reset()
        world, seal, ws = env.backend.world, SealCheck(), env.workspace
        kw = dict(flatness_tolerance=seal.flatness_tolerance, rim_points=72)
        bodies = world.sealable_bodies(rim_radius=seal.rim_radius, **kw)
        i, j = np.nonzero(bodies >= 0)
        xy = ws.pixel_to_world(i, j)[:, :2]
        play = np.array([world.top_edge_distance(int(b), p[None])[0] for b, p in
                         zip(bodies[i, j], xy, strict=True)]) - seal.rim_radius
        # PyBullet's rays hit up to ~1.5 mm outside a shape (its collision margin)
        assert play.min() > -2e-3  # a cell the sim's rim seals on leaves it room
        for extra in (0.003, 0.006):
            wider = world.sealable_bodies(rim_radius=seal.rim_radius + extra, **kw)[i, j] >= 0
            clear = np.abs(play - extra) > 0.0015
            assert clear.mean() > 0.6
            assert wider[clear].any() and (~wider[clear]).any()
            np.testing.assert_array_equal(wider[clear], play[clear] >= extra)
        # cells whose vertical ray meets no object: off every object's top
        cells = ws.pixel_to_world(*np.nonzero(np.ones(ws.shape, dtype=bool)))[:, :2]
        hits = [world.client.rayTestBatch([(x, y, 0.5) for x, y in cells[k:k + 4096]],
                                          [(x, y, -0.1) for x, y in cells[k:k + 4096]])
                for k in range(0, len(cells), 4096)]
        table = cells[[h[0] not in world.object_ids for batch in hits for h in batch]]
        assert 0 < len(table) < len(cells)
        for body in world.object_ids:
            assert not world.top_edge_distance(body, table).any()
    finally:
        env.close()

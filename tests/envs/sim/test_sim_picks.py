"""The suction primitive and seal check, in both motion modes."""

import math

import numpy as np
import pytest
import torch

from csar_torchrl.envs import SimUR5Env


def _pick_world(env, x, y):
    """Backend pick at world (x, y), z read from the current depth heightmap."""
    ws = env.workspace
    i, j = ws.world_to_pixel(x, y)
    z = float(env.backend.observe().depth[0, i, j])
    return env.backend.pick((int(i), int(j)), np.array([x, y, ws.table_z + z]))


def _yaw(env, body):
    c = env.backend.world.client
    return c.getEulerFromQuaternion(c.getBasePositionAndOrientation(body)[1])[2]


@pytest.mark.parametrize("motion,episodes", [("kinematic", 3), ("physics", 1)])
def test_centre_picks_succeed(motion, episodes):
    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
                    motion=motion, max_steps=None, max_consecutive_failures=None)
    try:
        trials = successes = 0
        for _ in range(episodes):
            td = env.reset()
            while td["object_count"].item() > 0:
                x, y, _ = env.object_positions()[0]
                i, j = env.workspace.world_to_pixel(x, y)
                td["action"] = torch.tensor(int(i) * 64 + int(j))
                out = env.step(td)["next"]
                trials += 1
                successes += int(out["suction_success"].item())
                if out["suction_success"].item():
                    assert out["reward"].item() >= 1000.0  # pixel centre within 5-10 mm
                    assert env.last_outcome.distance < 0.0075
                td = out
                if out["done"].item() or trials > 40:
                    break
        assert trials >= 10
        assert successes / trials >= 0.95
    finally:
        env.close()


@pytest.mark.parametrize("motion", ["kinematic", "physics"])
def test_table_and_edge_picks_fail(motion):
    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
                    motion=motion, num_objects=3)
    try:
        env.reset()
        world = env.backend.world
        (x0, x1), (y0, y1), _ = env.workspace.bounds
        free = [(x0 + 0.02, y0 + 0.02), (x1 - 0.02, y1 - 0.02), (x0 + 0.02, y1 - 0.02)]
        for x, y in free:
            if min(math.hypot(x - px, y - py) for px, py, _ in env.object_positions()) < 0.08:
                continue
            out = _pick_world(env, x, y)
            assert not out.success and out.info["seal"] == "sealed on the table, not an object"
        for body in world.object_ids:
            pos = world.object_position(body)
            yaw = _yaw(env, body)
            # 3 mm inside the cube's edge: the 1 cm rim hangs over the side
            for sign in (1, -1):
                ex = pos[0] + sign * 0.022 * math.cos(yaw)
                ey = pos[1] + sign * 0.022 * math.sin(yaw)
                out = _pick_world(env, ex, ey)
                assert not out.success, out.info
                assert out.info["seal"] in ("rim not on one surface", "rim not on a flat surface",
                                            "contact normal off the cup axis")
        assert env.backend.object_count() == 3
    finally:
        env.close()


def test_seal_checks_normal_angle():
    from csar_torchrl.envs.sim import SealCheck

    with pytest.raises(ValueError, match="max_normal_angle_deg"):
        SealCheck(max_normal_angle_deg=95.0)
    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
                    motion="kinematic", object_set="cylinders", num_objects=2)
    try:
        env.reset()
        world = env.backend.world
        body = world.object_ids[0]
        pos = world.object_position(body)
        radius = world.object_specs[body].parts[0].radius
        # on the rounded rim of a cylinder: rim leaks or the normal tilts -> no seal
        out = _pick_world(env, pos[0] + radius - 0.002, pos[1])
        assert not out.success
        out = _pick_world(env, pos[0], pos[1])
        assert out.success and out.distance < 1e-3
    finally:
        env.close()


def test_dropped_objects_leave_workspace_and_robot_returns_home(small_env):
    env = small_env
    env.reset()
    x, y, _ = env.object_positions()[0]
    before = env.backend.object_count()
    out = _pick_world(env, x, y)
    assert out.success and out.info["rise"] >= env.backend.min_rise
    assert env.backend.object_count() == before - 1
    assert not env.workspace.contains(*env.backend.world.object_position(out.object_id)[:2])
    tip, _ = env.backend.robot.tip_pose()
    np.testing.assert_allclose(tip, env.backend.robot.home_position, atol=2e-3)


def test_porous_objects_never_seal_though_their_tops_are_flat():
    """A porous cube's top passes every geometric part of the seal rule (flat, one body,
    rays from PyBullet) and still never holds; its solid twin does. The colour heightmap shows
    the difference, the depth heightmap does not."""
    import colorsys

    env = SimUR5Env(heightmap_size=64, heightmap_resolution=0.007, camera="orthographic",
                    motion="kinematic", num_objects=4, porous_fraction=0.5, seed=3)
    try:
        td = env.reset()
        world, seal = env.backend.world, env.backend.seal
        porous = world.porous_ids()
        assert len(porous) == 2
        kw = dict(rim_radius=seal.rim_radius, flatness_tolerance=seal.flatness_tolerance)
        geometry = world.sealable_bodies(**kw, include_porous=True)
        sealable = world.sealable_bodies(**kw)
        assert set(np.unique(geometry[geometry >= 0])) == set(world.object_ids)
        assert set(np.unique(sealable[sealable >= 0])) == set(world.object_ids) - porous
        depth = td["depth_heightmap"][0].numpy()
        color = td["color_heightmap"].permute(1, 2, 0).numpy() / 255.0
        heights = {}
        for body in world.object_ids:
            cells = np.argwhere(geometry == body)
            i, j = cells[len(cells) // 2]
            sat = colorsys.rgb_to_hsv(*color[i, j])[1]
            assert (sat < 0.35) if body in porous else (sat > 0.5), (body, sat)
            heights[body] = float(np.median(depth[geometry == body]))
        assert all(abs(h - 0.05) < 0.005 for h in heights.values())  # the same in depth
        for body in world.object_ids:  # the most central cell of each top
            cells = np.argwhere(geometry == body)
            i, j = cells[np.argmin(np.linalg.norm(cells - cells.mean(axis=0), axis=1))]
            x, y, _ = env.workspace.pixel_to_world(int(i), int(j), 0.0)
            out = _pick_world(env, x, y)
            assert out.success == (body not in porous), (body, out.info)
            if body in porous:
                assert out.info["seal"] == "porous top: air leaks through"
            else:  # the same scene again for the next pick (the picked cube back in place)
                env.set_seed(3)
                env.reset()
    finally:
        env.close()

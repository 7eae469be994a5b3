"""RealUR5Env over the simulated cell: seeding, robot-reset free spots, logging, object sets."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest
import torch

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real import RealityGap, RealUR5Env, RobotFaultError, SimulatedHardware
from csar_torchrl.envs.real.cell.backend_options import ResetOptions

FAST_WS = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
H = 64


def _blob_actions(td) -> list[int]:
    """Row-major actions at the centroids of the objects the depth heightmap shows, largest
    first (what a perfect policy would aim at; a deterministic function of the observation)."""
    occ = (td["depth_heightmap"][0].numpy() > 0.01).astype(np.uint8)
    n, _, stats, centroids = cv2.connectedComponentsWithStats(occ)
    order = sorted(range(1, n), key=lambda c: -stats[c, cv2.CC_STAT_AREA])
    return [int(round(centroids[c][1])) * H + int(round(centroids[c][0])) for c in order
            if stats[c, cv2.CC_STAT_AREA] >= 6]


def _true_action(sim, body) -> int:
    p = sim.cell.world.object_position(body)
    i, j = FAST_WS.world_to_pixel(p[0], p[1])
    return int(i) * H + int(j)


def _inside(sim) -> list[int]:
    w = sim.cell.world
    return [b for b in w.object_ids if FAST_WS.contains(*w.object_position(b)[:2])]


def _rollout(env, seed: int) -> list[torch.Tensor]:
    """set_seed, reset, picks at the observed objects (some succeed, some hit protective
    stops or seal failures), a robot reset (free-spot choice), more picks."""
    env.set_seed(seed)
    td = env.reset()
    out = [td["color_heightmap"].clone(), td["depth_heightmap"].clone()]
    for episode in range(2):
        for _ in range(4):
            actions = _blob_actions(td) or [0]
            td["action"] = torch.tensor(actions[0])
            nxt = env.step(td)["next"]
            out += [nxt[k].clone() for k in ("color_heightmap", "depth_heightmap", "reward",
                                             "object_count", "suction_success")]
            td = nxt
        if episode == 0:
            td = env.reset()
            out += [td["color_heightmap"].clone(), td["depth_heightmap"].clone(),
                    td["object_count"].clone()]
    return out


def test_set_seed_then_reset_is_reproducible_across_envs_and_after_use():
    a = RealUR5Env.fast(num_objects=6, max_steps=None, max_consecutive_failures=None)
    b = RealUR5Env.fast(num_objects=6, seed=5, max_steps=None, max_consecutive_failures=None)
    try:
        ref = _rollout(a, 11)
        assert float(sum(t.sum() for t in ref[2::5])) > 0  # some picks were rewarded
        _rollout(b, 3)  # b is used first: objects in the bin, rngs advanced
        got = _rollout(b, 11)
        assert len(got) == len(ref)
        assert all(torch.equal(x, y) for x, y in zip(ref, got, strict=True))
        again = _rollout(a, 11)  # the same env, re-seeded after use
        assert all(torch.equal(x, y) for x, y in zip(ref, again, strict=True))
        other = _rollout(a, 12)
        assert not torch.equal(ref[1], other[1])  # another seed, another layout
    finally:
        a.close()
        b.close()


def test_set_seed_redraws_the_calibration_error_like_a_fresh_cell():
    hw = SimulatedHardware(FAST_WS, camera_resolution=(160, 90), num_objects=3, seed=0)
    fresh = SimulatedHardware(FAST_WS, camera_resolution=(160, 90), num_objects=3, seed=4)
    try:
        cal = hw.reseed(4)
        np.testing.assert_array_equal(cal.T_base_camera, fresh.calibration.T_base_camera)
        np.testing.assert_array_equal(hw.camera.gain, fresh.camera.gain)
        for p, q in zip(hw.true_object_positions(), fresh.true_object_positions(), strict=True):
            np.testing.assert_allclose(p, q)
    finally:
        hw.close()
        fresh.close()


def test_robot_reset_with_ten_cubes_never_runs_out_of_free_spots():
    sim = SimulatedHardware(FAST_WS, camera_resolution=(320, 180), num_objects=10, seed=2)
    env = RealUR5Env.fast(hardware=sim, num_objects=10, max_steps=None,
                          max_consecutive_failures=None)
    try:
        td = env.reset()
        repositioned = 0
        for _ in range(16):
            for body in _inside(sim)[:10]:
                td["action"] = torch.tensor(_true_action(sim, body))
                td = env.step(td)["next"]
            in_bin = env.backend.num_objects - env.backend.object_count()
            failures = env.backend.bin_pick_failures
            td = env.reset()  # must never raise RobotFaultError
            repositioned += in_bin - (env.backend.bin_pick_failures - failures)
            inside = _inside(sim)
            assert len(inside) == env.backend.object_count()
            pos = np.array([sim.cell.world.object_position(b) for b in inside])
            d = np.hypot(*(pos[:, None, :2] - pos[None, :, :2]).transpose(2, 0, 1))
            d += np.eye(len(pos))
            assert d.min() > 0.065  # cubes of 6.5 cm never put down into each other
            assert np.allclose(pos[:, 2], 0.0325, atol=2e-3)  # flat on the table
        assert repositioned >= 135  # 154 for seed 2
    finally:
        env.close()


def test_robot_reset_raises_only_when_nothing_fits_and_says_why():
    env = RealUR5Env.fast(num_objects=10, reset=ResetOptions(placement_margin=0.25))
    try:
        td = env.reset()
        for a in _blob_actions(td)[:6]:
            td["action"] = torch.tensor(a)
            td = env.step(td)["next"]
            if int(td["object_count"]) < 10:
                break
        assert int(td["object_count"]) < 10
        with pytest.raises(RobotFaultError, match=r"objects are in it.*clearance of \d+ mm"):
            env.reset()
    finally:
        env.close()


def test_diagnostics_go_to_logging_not_stdout(caplog, capsys):
    env = RealUR5Env.fast(num_objects=4, reality_gap=RealityGap(protective_stop_prob=1.0))
    try:
        td = env.reset()
        capsys.readouterr()
        with caplog.at_level(logging.DEBUG, logger="csar_torchrl.envs.real"):
            td["action"] = torch.tensor(_blob_actions(td)[0])
            env.step(td)
        assert env.protective_stop
        assert capsys.readouterr().out == ""
        warn = [r for r in caplog.records if r.levelno == logging.WARNING]
        assert any("protective stop" in r.getMessage() for r in warn)
        assert all(r.name.startswith("csar_torchrl.envs.real") for r in caplog.records)
        assert any(r.levelno == logging.INFO and "recovered" in r.getMessage()
                   for r in caplog.records)
    finally:
        env.close()


@pytest.mark.parametrize("object_set", ["cubes", "cylinders", "novel"])
def test_object_sets_build_pick_and_reset(object_set):
    sim = SimulatedHardware(FAST_WS, camera_resolution=(320, 180), num_objects=6,
                            object_set=object_set, seed=1)
    env = RealUR5Env.fast(hardware=sim, num_objects=6, max_steps=None,
                          max_consecutive_failures=None)
    try:
        names = {s.name.rsplit("_", 1)[0] for s in sim.cell.world.object_specs.values()}
        expected = {"cubes": {"cube"}, "cylinders": {"cylinder"},
                    "novel": {"prism", "l_shape", "stepped", "hexagon"}}[object_set]
        assert names == expected
        td = env.reset()
        assert int(td["object_count"]) == 6
        tries = successes = 0
        for _ in range(6):
            actions = _blob_actions(td)
            if not actions:
                break
            td["action"] = torch.tensor(actions[0])
            td = env.step(td)["next"]
            tries += 1
            successes += bool(td["suction_success"])
        if object_set != "novel":
            assert successes >= 0.7 * tries and tries >= 5
        assert env.backend.object_count() == 6 - successes
        td = env.reset()  # the robot puts them back (bin heights measured at each pick)
        assert int(td["object_count"]) == 6 - env.backend.bin_pick_failures
        assert len(_inside(sim)) == int(td["object_count"])
    finally:
        env.close()


def test_unknown_object_set_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown object_set 'spheres'.*'cubes'.*'novel'"):
        RealUR5Env.fast(object_set="spheres")


def test_free_spot_falls_back_to_a_full_scan_and_keeps_the_clearance():
    env = RealUR5Env.fast(num_objects=2, reset=ResetOptions(free_spot_samples=2))
    try:
        be = env.backend
        occ = np.ones(FAST_WS.shape, dtype=bool)
        occ[20:44, 30:54] = False  # one free pocket of 24 x 24 cells (16.8 cm)
        be.planner.objects, be.planner.placed = occ, []
        spots = {be.planner.free_spot() for _ in range(20)}
        assert None not in spots and len(spots) > 1  # found by the scan, still random
        need = be.object_radius + be.placement_margin
        ii, jj = np.nonzero(occ)
        centres = FAST_WS.pixel_to_world(ii, jj)[:, :2]
        for x, y in spots:
            i, j = FAST_WS.world_to_pixel(x, y)
            assert 20 <= i < 44 and 30 <= j < 54
            # every occupied cell (its nearest edge: half a cell nearer) is >= the clearance away
            gap = np.hypot(centres[:, 0] - x, centres[:, 1] - y).min() - 0.5 * FAST_WS.resolution
            assert gap >= need - 0.5 * FAST_WS.resolution
        be.planner.placed = [spots.pop()]  # a put-down takes the pocket's room
        assert be.planner.free_spot() is None
    finally:
        env.close()

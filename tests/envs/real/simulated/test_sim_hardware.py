"""The realistic simulated real cell: sealable tops, calibration residual, reset from the bin."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.objects import top_inradius
from csar_torchrl.envs.real import RealUR5Env, SimulatedHardware

WS = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)


def _cell(object_set: str, seed: int, n: int = 6) -> tuple[SimulatedHardware, RealUR5Env]:
    hw = SimulatedHardware(WS, camera_resolution=(320, 180), num_objects=n,
                           object_set=object_set, seed=seed)
    return hw, RealUR5Env.fast(hardware=hw, num_objects=n)


@pytest.mark.parametrize("object_set", ["cylinders", "novel", "unseen"])
def test_every_top_leaves_room_for_the_13mm_rim_cup(object_set):
    hw = SimulatedHardware(WS, camera_resolution=(32, 18), num_objects=8, object_set=object_set)
    try:
        rim = hw.cell.seal.rim_radius
        assert rim == pytest.approx(0.013)
        for seed in range(12):
            hw.reseed(seed)
            specs = list(hw.cell.world.object_specs.values())
            heights = {round(s.height, 3) for s in specs}
            assert len(heights) > 1  # objects of different heights
            room = [top_inradius(s) - rim for s in specs]
            assert min(room) >= 0.005, (seed, [s.name for s in specs], room)
    finally:
        hw.close()


def test_calibration_residual_moves_the_heightmap_by_a_few_mm():
    """Table points seen by the true camera and projected with the calibrated extrinsic land
    within a few mm of where they are (the residual of a real hand-eye calibration)."""
    (x0, x1), (y0, y1), _ = WS.bounds
    xs, ys = np.meshgrid(np.linspace(x0, x1, 9), np.linspace(y0, y1, 9))
    pts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size), np.ones(xs.size)])
    shifts = []
    for seed in range(8):
        hw = SimulatedHardware(WS, camera_resolution=(32, 18), num_objects=1, seed=seed)
        try:
            seen = hw.calibration.T_base_camera @ np.linalg.inv(hw.T_base_camera_true) @ pts
            # where the camera ray through the seen point meets the table (z = 0)
            eye = hw.calibration.T_base_camera[:3, 3:4]
            t = eye[2] / (eye[2] - seen[2])
            hit = eye + (seen[:3] - eye) * t
            shifts.append(np.hypot(hit[0] - pts[0], hit[1] - pts[1]))
        finally:
            hw.close()
    shifts = np.concatenate(shifts)
    assert shifts.max() < 0.0065 and 0.001 < shifts.mean() < 0.005


def test_a_carried_object_keeps_its_yaw_and_grip_point():
    hw, env = _cell("novel", seed=3)
    try:
        world, c = hw.cell.world, hw.cell.world.client
        td = env.reset()
        ok = world.sealable_cells(rim_radius=hw.cell.seal.rim_radius,
                                  flatness_tolerance=hw.cell.seal.flatness_tolerance)
        # a sealable cell far from the workspace centre: the UR5 model's wrist turns on the
        # way to the bin, a real top-down tool does not
        ii, jj = np.nonzero(ok)
        k = int(np.argmax(np.hypot(ii - 32, jj - 32)))
        i, j = int(ii[k]), int(jj[k])
        x, y, _ = WS.pixel_to_world(i, j, 0.0)
        before = {b: c.getBasePositionAndOrientation(b) for b in world.object_ids}
        td["action"] = torch.tensor(i * 64 + j)
        assert bool(env.step(td)["next", "suction_success"])
        moved = [b for b in world.object_ids
                 if not np.allclose(c.getBasePositionAndOrientation(b)[0], before[b][0])]
        assert len(moved) == 1
        (body,) = moved
        pos0, orn0 = before[body]
        pos1, orn1 = c.getBasePositionAndOrientation(body)
        yaw0, yaw1 = (c.getEulerFromQuaternion(o)[2] for o in (orn0, orn1))
        assert abs(math.remainder(yaw1 - yaw0, 2 * math.pi)) < 1e-3
        bx, by = env.backend.bin_slots[0]
        np.testing.assert_allclose(np.subtract(pos1[:2], (bx, by)),
                                   np.subtract(pos0[:2], (x, y)), atol=1e-3)
    finally:
        env.close()


def test_reset_retries_a_bin_pick_whose_seal_fails_once():
    hw, env = _cell("cylinders", seed=1)
    try:
        td = env.reset()
        world = hw.cell.world
        for body in world.objects_in_workspace()[:3]:
            i, j = WS.world_to_pixel(*world.object_position(body)[:2])
            td["action"] = torch.tensor(int(i) * 64 + int(j))
            td = env.step(td)["next"]
        in_bin = 6 - env.backend.object_count()
        assert in_bin >= 2
        grip, failed = hw.gripper.grip, []

        def leaky_grip(**kw):  # the first seal in the bin leaks (dust on the cup)
            tip, _ = hw.cell.robot.tip_pose()
            if not failed and not WS.contains(tip[0], tip[1]):
                failed.append(tuple(tip))
                return False
            return grip(**kw)

        hw.gripper.grip = leaky_grip
        td = env.reset()
        assert failed, "the reset never picked from the bin"
        assert env.backend.bin_pick_failures == 0
        assert int(td["object_count"]) == 6 == len(world.objects_in_workspace())
    finally:
        env.close()


@pytest.mark.parametrize("object_set", ["cubes", "cylinders", "novel"])
def test_robot_reset_puts_every_object_back_from_the_bin(object_set):
    from csar_torchrl.training.evaluate import GroundTruthOracle

    hw, env = _cell(object_set, seed=4)
    try:
        oracle = GroundTruthOracle(env)
        td = env.reset()
        put = 0
        for _ in range(3):
            for _ in range(4):
                td = oracle(td)
                step, td = env.step_and_maybe_reset(td)
                put += bool(step["next", "suction_success"])
            td = env.reset()
            assert int(td["object_count"]) == 6 == len(hw.cell.world.objects_in_workspace())
        assert put >= 9 and env.backend.bin_pick_failures == 0
    finally:
        env.close()


def test_porous_objects_never_seal_in_the_simulated_real_cell():
    """The cell's strict cup on a porous cube: no seal (and no seal failure to blame: they are
    off); on its solid twin, a seal. A real robot's objects are what lies on its table, so the
    env refuses to make porous ones over hardware it did not build."""
    from csar_torchrl.envs.real.simulated import RealityGap

    hw = SimulatedHardware(WS, camera_resolution=(320, 180), num_objects=2, seed=4,
                           porous_fraction=0.5, reality_gap=RealityGap(seal_failure_prob=0.0))
    env = RealUR5Env.fast(hardware=hw, num_objects=2)
    try:
        world = hw.cell.world
        (porous,) = world.porous_ids()
        for body in sorted(world.object_ids, key=lambda b: b != porous):  # the porous one first
            td = env.reset()
            i, j = WS.world_to_pixel(*world.object_position(body)[:2])
            td["action"] = torch.tensor(int(i) * 64 + int(j))
            assert bool(env.step(td)["next", "suction_success"]) == (body != porous)
        with pytest.raises(ValueError, match="porous_fraction=0.5 makes porous objects"):
            RealUR5Env.fast(hardware=hw, num_objects=2, porous_fraction=0.5)
    finally:
        env.close()
    env = RealUR5Env.fast(num_objects=3, porous_fraction=0.34)  # the env builds the cell
    try:
        assert len(env.backend.gripper.cell.world.porous_ids()) == 1
        assert env.config["porous_fraction"] == 0.34
    finally:
        env.close()


@pytest.mark.parametrize("field, value", [
    ("scale", float("nan")), ("scale", float("inf")), ("scale", -1.0), ("scale", "1"),
    ("missing_fraction", 1.5), ("seal_failure_prob", float("nan")),
    ("extrinsic_translation_error", 1e308), ("cup_compliance", -0.01), ("scale", True),
    ("distortion", (float("nan"), 0, 0, 0, 0)), ("distortion", (0.1, 0.2)),
])
def test_reality_gap_refuses_non_finite_and_out_of_range_values(field, value):
    from csar_torchrl.envs.real.simulated import RealityGap

    with pytest.raises(ValueError, match=f"RealityGap.{field}"):
        RealityGap(**{field: value})


def test_reality_gap_ranges_cover_every_scalar_field():
    import dataclasses

    from csar_torchrl.envs.real.simulated.gap import _GAP_RANGES, RealityGap

    scalars = {f.name for f in dataclasses.fields(RealityGap)} - {"distortion"}
    assert scalars == set(_GAP_RANGES)
    RealityGap()  # the defaults are inside their ranges
    RealityGap(scale=0.0)

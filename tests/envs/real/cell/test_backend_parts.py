"""The hardware backend's parts on their own (options, bin, free-spot planner, reset policies)
and RealUR5Env's EnvBase options and grouped backend options."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real import RealUR5Env, RobotFaultError, SimulatedHardware
from csar_torchrl.envs.real.cell.backend_options import (
    CellObjects,
    MotionOptions,
    PickOptions,
    RecoveryOptions,
    ResetOptions,
)
from csar_torchrl.envs.real.cell.bin_slots import BinSlots, cube_bin_slots
from csar_torchrl.envs.real.cell.placement import FreeSpotPlanner, object_pixels
from csar_torchrl.envs.real.cell.reset_policy import NoReset, OperatorReset, RobotReset
from csar_torchrl.envs.real.interfaces import HardwareSource

WS = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)


@pytest.mark.parametrize("make, message", [
    (lambda: ResetOptions(mode="teleport"), "ResetOptions.mode 'teleport' unknown"),
    (lambda: ResetOptions(placement_margin=-0.01), "placement_margin must be >= 0"),
    (lambda: ResetOptions(bin_pick_attempts=0), "bin_pick_attempts must be >= 1"),
    (lambda: RecoveryOptions(max_attempts=0), "max_attempts must be >= 1"),
    (lambda: PickOptions(press_depth=float("nan")), "PickOptions.press_depth"),
    (lambda: MotionOptions(travel_speed=0.0), "MotionOptions.travel_speed"),
    (lambda: CellObjects(count=0), "CellObjects.count"),
])
def test_options_refuse_bad_values_naming_the_field(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_cube_bin_slots_are_rows_beside_the_workspace_and_match_the_simulated_cell():
    slots = cube_bin_slots(WS, 7, 0.065)
    (x0, _), (y0, _), _ = WS.bounds
    assert len(slots) == 7 and all(y < y0 for _, y in slots)  # outside, on the -y side
    assert slots[5][1] < slots[0][1] and slots[5][0] == pytest.approx(slots[0][0])  # 2nd row
    assert np.diff([x for x, _ in slots[:5]]) == pytest.approx([0.085] * 4)
    hw = SimulatedHardware(WS, camera_resolution=(160, 90), num_objects=3)
    try:
        assert isinstance(hw, HardwareSource)
        assert hw.bin_slots(7) == slots
    finally:
        hw.close()


def test_bin_slots_bookkeeping_and_a_full_bin():
    bins = BinSlots([(0.3, -0.3), (0.4, -0.3)])
    bins.put(bins.next_free(), height=0.03)
    bins.put(bins.next_free(), height=0.05)
    assert bins.occupied() == [0, 1] and bins.height(1, 0.065) == 0.05
    with pytest.raises(RobotFaultError, match="all bin slots are full"):
        bins.next_free()
    bins.take(0)
    assert bins.next_free() == 0 and bins.height(0, 0.065) == 0.065
    bins.empty_all()
    assert bins.count() == 0


def test_free_spot_planner_keeps_clear_of_objects_and_put_downs_and_is_seeded():
    depth = np.zeros(WS.shape)
    depth[:, : WS.shape[1] // 2] = 0.05  # columns j < W/2: the low-x half is covered
    planner = FreeSpotPlanner(WS, object_radius=0.03, margin=0.01, seed=4)
    planner.look(depth)
    occ = object_pixels(depth, WS.resolution)
    spots = [planner.free_spot() for _ in range(20)]
    for x, y in spots:
        i, j = WS.world_to_pixel(x, y)
        assert not occ[int(i), int(j)]
        covered_edge = WS.bounds[0][0] + 0.5 * 0.448  # x of the covered half's edge
        assert x - covered_edge >= 0.03 + 0.01 - WS.resolution
    again = FreeSpotPlanner(WS, object_radius=0.03, margin=0.01, seed=4)
    again.look(depth)
    assert [again.free_spot() for _ in range(20)] == spots  # same seed, same spots
    planner.put_down(*spots[0])
    for _ in range(20):
        x, y = planner.free_spot()
        assert np.hypot(x - spots[0][0], y - spots[0][1]) >= 2 * 0.03 + 0.01


def test_reset_options_pick_the_reset_policy():
    env_kw = dict(num_objects=3, max_steps=None, max_consecutive_failures=None)
    for mode, cls in (("robot", RobotReset), ("operator", OperatorReset), ("none", NoReset)):
        env = RealUR5Env.fast(reset={"mode": mode, "operator_prompt": print}, **env_kw)
        try:
            assert type(env.backend.reset_policy) is cls
            assert env.config["reset_mode"] == mode
        finally:
            env.close()


def test_real_env_takes_envbase_options_like_the_sim_env():
    env = RealUR5Env.fast(num_objects=3, run_type_checks=True, allow_done_after_reset=True,
                          batch_size=())
    try:
        assert env.run_type_checks and env._allow_done_after_reset
        td = env.rand_step(env.reset())  # type checks run on every step
        assert td["next", "reward"].dtype == torch.float32
    finally:
        env.close()
    with pytest.raises(ValueError, match="unbatched"):
        RealUR5Env.fast(num_objects=3, batch_size=(2,))

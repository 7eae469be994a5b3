"""SimUR5Env as a TorchRL and Gymnasium citizen: specs, batching, collectors, determinism,
bad input."""

import functools

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

import csar_torchrl.envs as envs_pkg
from csar_torchrl.envs import PinholeCamera, SimUR5Env

from .sim_configs import SMALL

TINY = dict(SMALL, heightmap_size=32, heightmap_resolution=0.014, num_objects=4)


def test_paper_default_config_specs():
    env = SimUR5Env()
    try:
        assert env.workspace.shape == (224, 224) and env.workspace.resolution == 0.002
        assert env.workspace.size == pytest.approx((0.448, 0.448))
        assert env.backend.num_objects == 10 and env.backend.object_size == 0.05
        k = env.backend.pinhole_camera.intrinsics
        assert (k.width, k.height) == (640, 480)
        assert env.backend.camera_mode == "pinhole" and env.backend.robot.motion == "physics"
        assert env.action_spec.n == 224 * 224 and env.action_spec.dtype == torch.int64
        check_env_specs(env)  # resets and rolls out with physics + pinhole
        td = env.reset()
        assert td["object_count"].item() == 10
        assert td["depth_heightmap"].max().item() == pytest.approx(0.05, abs=0.002)
        for _ in range(2):  # centre picks, faithful mode: 2 mm pixels -> within 5 mm -> 2000
            x, y, _ = env.object_positions()[0]
            i, j = env.workspace.world_to_pixel(x, y)
            td["action"] = torch.tensor(int(i) * 224 + int(j))
            td = env.step(td)["next"]
            assert td["suction_success"].item() and td["reward"].item() == 2000.0
        assert td["object_count"].item() == 8
    finally:
        env.close()


def test_small_config_specs_and_rollout(small_env):
    check_env_specs(small_env)
    roll = small_env.rollout(5, break_when_any_done=False)
    assert roll["next", "reward"].shape == (5, 1)
    assert roll["action"].dtype == torch.int64 and roll["action"].shape == (5,)
    assert roll["next", "depth_heightmap"].shape == (5, 1, 64, 64)
    assert torch.isfinite(roll["next", "depth_heightmap"]).all()


def _run(seed, actions, **kw):
    env = SimUR5Env(**kw)
    try:
        env.set_seed(seed)
        td = env.reset()
        frames = [td.clone().set("reward", torch.zeros(1))]
        for a in actions:
            td["action"] = torch.tensor(a)
            td = env.step(td)["next"]
            frames.append(td.clone())
        return torch.stack(frames)
    finally:
        env.close()


@pytest.mark.parametrize("motion", ["kinematic", "physics"])
def test_seed_determinism(motion):
    kw = dict(SMALL, motion=motion, num_objects=5)
    probe = SimUR5Env(**kw)
    probe.set_seed(11)
    probe.reset()
    # half the actions aim at objects so that the rollout contains successes
    actions = []
    for x, y, _ in probe.object_positions()[:3]:
        i, j = probe.workspace.world_to_pixel(x, y)
        actions += [int(i) * 64 + int(j), 7]
    probe.close()
    a = _run(11, actions, **kw)
    b = _run(11, actions, **kw)
    assert a["reward"][1:].sum() > 0
    assert (a == b).all()
    c = _run(12, actions, **kw)
    assert not torch.equal(a["depth_heightmap"][0], c["depth_heightmap"][0])


@pytest.mark.parametrize("motion", ["kinematic", "physics"])
def test_reseeding_a_used_env_replays_exactly(motion):
    env = SimUR5Env(**dict(SMALL, motion=motion))
    try:
        runs = []
        for _ in range(2):
            env.set_seed(3)
            td = env.reset()
            x, y, _ = env.object_positions()[0]
            i, j = env.workspace.world_to_pixel(x, y)
            td["action"] = torch.tensor(int(i) * 64 + int(j))
            runs.append((td.clone(), env.step(td)["next"].clone()))
        (r0, n0), (r1, n1) = runs
        assert (r0 == r1).all() and (n0 == n1).all()
        assert n0["suction_success"].item()
    finally:
        env.close()


def test_serial_env_and_parallel_env_with_collector():
    make = functools.partial(SimUR5Env, **TINY)
    serial = SerialEnv(2, make)
    roll = serial.rollout(3, break_when_any_done=False)
    assert roll["next", "suction_success"].shape == (2, 3, 1)
    serial.close()
    parallel = ParallelEnv(2, make)
    collector = Collector(parallel, None, frames_per_batch=8, total_frames=16)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    assert batches[0]["next", "color_heightmap"].shape == (2, 4, 3, 32, 32)
    assert batches[0]["next", "color_heightmap"].dtype == torch.uint8


def test_gymnasium_registration_and_check_env():
    assert envs_pkg.GYM_ID in gym.registry
    env = gym.make(envs_pkg.GYM_ID, render_mode="rgb_array", **TINY)
    try:
        check_env(env.unwrapped)  # infos compare equal: "no distance" is -1, not NaN
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert env.render().shape == (32, 32, 3)
        again, _ = env.reset(seed=0)
        assert (again["depth_heightmap"] == obs["depth_heightmap"]).all()
        assert env.action_space.n == 32 * 32
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert isinstance(reward, float) and "suction_success" in info
        with pytest.raises(ValueError, match="not in Discrete"):
            env.unwrapped.step(32 * 32)
    finally:
        env.close()


def test_bad_inputs_raise_clear_errors(small_env):
    td = small_env.reset()
    td["action"] = torch.tensor(64 * 64)
    with pytest.raises(ValueError, match=r"outside \[0, 4096\)"):
        small_env.step(td)
    with pytest.raises(ValueError, match="Unknown object set 'marbles'"):
        SimUR5Env(**dict(SMALL, object_set="marbles"))
    with pytest.raises(ValueError, match="heightmap_size 64 does not match the workspace"):
        SimUR5Env(heightmap_size=64)  # 0.448 m at 0.002 m/px is 224 px
    low = PinholeCamera.top_down(center=(0.45, 0.0), height=0.25)
    with pytest.raises(ValueError, match="camera cannot see the whole workspace"):
        SimUR5Env(**dict(SMALL, camera="pinhole", pinhole_camera=low))
    with pytest.raises(ValueError, match="Unknown camera"):
        SimUR5Env(**dict(SMALL, camera="fisheye"))
    with pytest.raises(ValueError, match="Unknown motion"):
        SimUR5Env(**dict(SMALL, motion="teleport"))
    with pytest.raises(ValueError, match="cannot reach"):
        SimUR5Env(**dict(SMALL, workspace_center=(1.2, 0.0)))
    crowded = SimUR5Env(**dict(SMALL, num_objects=80))
    with pytest.raises(ValueError, match="lower num_objects"):
        crowded.reset()
    crowded.close()


def test_episode_terminates_when_workspace_empty():
    env = SimUR5Env(**dict(SMALL, num_objects=2, max_steps=None))
    try:
        td = env.reset()
        for _ in range(2):
            x, y, _ = env.object_positions()[0]
            i, j = env.workspace.world_to_pixel(x, y)
            td["action"] = torch.tensor(int(i) * 64 + int(j))
            td = env.step(td)["next"]
        assert td["terminated"].item() and td["done"].item() and not td["truncated"].item()
        assert td["object_count"].item() == 0
        # auto-reset in step_and_maybe_reset repositions the objects
        # the next reset repositions all objects
        assert env.reset()["object_count"].item() == 2
    finally:
        env.close()


def test_envbase_kwargs_and_action_mask_on_the_spec():
    import inspect

    params = inspect.signature(SimUR5Env.__init__).parameters
    assert {"batch_size", "run_type_checks", "allow_done_after_reset"} <= set(params)
    env = SimUR5Env(**TINY, action_mask=True, batch_size=(), run_type_checks=True)
    try:
        check_env_specs(env)
        td = env.reset()
        assert torch.equal(env.action_spec.mask, td["action_mask"])
        for _ in range(5):
            td = env.rand_step(td)
            assert td["action_mask"][td["action"]]  # on an object, as the mask says
            td = td["next"] if not td["next", "done"] else env.reset()
    finally:
        env.close()
    with pytest.raises(ValueError, match="unbatched"):
        SimUR5Env(**TINY, batch_size=[2])


def _footprints(env):
    return sorted(round(s, 4) for s in (env.backend.world.object_specs[b].footprint_radius
                                        for b in env.backend.world.object_ids))


def test_footprint_scale_fixed_and_drawn_per_scene():
    from csar_torchrl.envs.objects import make_object_specs, max_footprint_radius

    base = dict(SMALL, object_set="novel", num_objects=4, seed=5)
    env = SimUR5Env(**base, footprint_scale=1.3)
    try:
        env.reset()
        specs = make_object_specs("novel", 4, np.random.default_rng(5), footprint_scale=1.3)
        # a fixed scale draws nothing more: the scene's shapes are those of make_object_specs
        assert _footprints(env) == sorted(round(s.footprint_radius, 4) for s in specs)
    finally:
        env.close()
    env = SimUR5Env(**base, footprint_scale=(1.0, 1.5))
    try:
        radii = []
        for _ in range(6):
            env.reset()
            radii.append(_footprints(env))
        # drawn per scene: the scenes' sizes differ, and stay within the range's bounds
        assert len({tuple(r) for r in radii}) == 6
        top = max_footprint_radius("novel", footprint_scale=1.5)
        assert all(r <= top + 1e-4 for rs in radii for r in rs)
        # some scene is larger than any scene at the sim's own size can be
        assert max(max(rs) for rs in radii) > max_footprint_radius("novel", footprint_scale=1.0)
        assert env.config["footprint_scale"] == (1.0, 1.5)
    finally:
        env.close()


@pytest.mark.parametrize("bad", [(1.5, 1.0), (1.0,), (1.0, float("nan")), 4.0, float("inf")])
def test_bad_footprint_scale_raises(bad):
    with pytest.raises(ValueError, match="footprint_scale"):
        SimUR5Env(**SMALL, object_set="mixed", footprint_scale=bad)


def test_crowded_scenes_retry_the_layout_instead_of_failing():
    # 10 mixed objects at 1.5x: a single random sequential layout fails in about 1 scene of
    # 30 (measured), a new layout then succeeds
    env = SimUR5Env(**SMALL, object_set="mixed", num_objects=10, footprint_scale=1.5, seed=3)
    try:
        for _ in range(40):
            assert env.reset()["object_count"].item() == 10
    finally:
        env.close()


@pytest.mark.parametrize("reward", ["graded", "clearance"])
def test_reward_map_is_the_reward_the_pick_primitive_earns(reward):
    """The ground-truth reward map against the oracle it models: the kinematic pick itself.
    Picks on sealable cells (every graded band) and on other object cells; the executed pick's
    reward must equal the map at its pixel."""
    env = SimUR5Env(**dict(SMALL, object_set="mixed", num_objects=10), reward_map=True, seed=3,
                    reward=reward)
    try:
        assert env.observation_spec["reward_map"].shape == (64, 64)
        rng = np.random.default_rng(0)
        bands, n = set(), 0
        for trial in range(24):
            td = env.reset()
            rmap = td["reward_map"]
            assert rmap.dtype == torch.float32 and rmap.shape == (64, 64)
            on_object = td["depth_heightmap"][0] > 0.005
            assert bool((rmap[~on_object] == 0).all())  # the table never pays
            flat = rmap.flatten().numpy()
            sealable = np.flatnonzero(flat > 0)
            cells = sealable if trial % 2 == 0 else np.flatnonzero(on_object.flatten().numpy())
            action = int(rng.choice(cells))
            bands.add(float(flat[action]))
            td["action"] = torch.tensor(action)
            out = env.step(td)
            assert float(out["next", "reward"]) == float(flat[action]), (trial, action)
            outcome = env.last_outcome
            if reward == "clearance" and outcome.success:  # paid by the play the pick left
                assert env.reward_fn(True, outcome.clearance) == float(flat[action])
            n += 1
            # the map of the next state is the map of the scene after the pick
            assert "reward_map" in out["next"].keys()
        assert {0.0, 2000.0} <= bands and len(bands) >= 3  # failures and several bands
    finally:
        env.close()


def test_reward_map_is_off_by_default_and_refused_without_ground_truth():
    env = SimUR5Env(**TINY)
    try:
        assert "reward_map" not in env.observation_spec.keys()
        assert "reward_map" not in env.reset().keys()
    finally:
        env.close()
    from csar_torchrl.envs import SuctionPickEnv
    from tests.envs.test_suction_env import GridBackend  # a backend with no ground truth

    with pytest.raises(ValueError, match="reward_map=True needs a backend"):
        SuctionPickEnv(GridBackend(), reward_map=True)

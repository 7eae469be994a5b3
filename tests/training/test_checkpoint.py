"""Checkpoints: atomic save, weights_only load, clear errors, exact resume of a trajectory."""

import random

import numpy as np
import pytest
import torch
from torchrl.envs.utils import step_mdp

from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import (
    AgentConfig,
    CheckpointError,
    PixelDQNAgent,
    capture_rng_state,
    load_agent_checkpoint,
    load_checkpoint,
    restore_rng_state,
    save_agent_checkpoint,
    save_checkpoint,
)
from tests.fake_backend import fake_suction_env

H = 16


def _agent(env, size=H, **kw):
    torch.manual_seed(0)
    net = SuctionNet("lite", heightmap_size=size, lite_width=4, lite_stride=2)
    return PixelDQNAgent(net, action_spec=env.action_spec, config=AgentConfig(
        batch_size=3, target_update_interval=2, annealing_num_steps=5, **kw))


def _seed(seed):
    # PrioritizedSampler draws from NumPy's global RNG on CPU, the rest from torch's
    torch.manual_seed(seed)
    np.random.seed(seed)


def _steps(agent, env, t0, t1):
    """Plays steps t0..t1-1; each step's scene comes from a seed so runs are comparable."""
    out = []
    for t in range(t0, t1):
        env.set_seed(1000 + t)
        td = agent.act(env.reset())
        td = env.step(td)
        agent.add(td)
        loss = agent.train_step()["loss"]
        out.append((int(td["action"]), loss))
        step_mdp(td)
    return out


def test_rng_capture_restore_survives_weights_only(tmp_path):
    state = capture_rng_state()
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    save_checkpoint(tmp_path / "rng.pt", {"rng": state})
    restore_rng_state(load_checkpoint(tmp_path / "rng.pt")["rng"])
    b = (random.random(), np.random.rand(), torch.rand(1).item())
    assert a == b
    with pytest.raises(CheckpointError, match="malformed"):
        restore_rng_state({"python": {}})


def test_save_is_atomic_and_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"x": torch.arange(3)})
    save_checkpoint(path, {"x": torch.arange(4)})
    assert torch.equal(load_checkpoint(path)["x"], torch.arange(4))
    with pytest.raises(Exception):  # noqa: B017 - a lambda cannot be pickled
        save_checkpoint(path, {"x": lambda: 0})
    assert torch.equal(load_checkpoint(path)["x"], torch.arange(4))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]  # no temp files left


def test_corrupted_foreign_and_missing_checkpoints_give_clear_errors(tmp_path):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"w": torch.randn(100)})
    data = path.read_bytes()
    (tmp_path / "torn.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupted"):
        load_checkpoint(tmp_path / "torn.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupted"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"w": torch.zeros(1)}, tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not a csar_torchrl checkpoint"):
        load_checkpoint(tmp_path / "plain.pt")
    # weights_only=True refuses arbitrary pickled objects
    torch.save({"__magic__": "csar_torchrl-checkpoint", "obj": np.random.RandomState(0)},
               tmp_path / "pickled.pt")
    with pytest.raises(CheckpointError, match="weights_only"):
        load_checkpoint(tmp_path / "pickled.pt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_mismatched_agent_checkpoint(tmp_path):
    env, env32 = fake_suction_env(H), fake_suction_env(32)
    agent = _agent(env)
    _steps(agent, env, 0, 2)
    save_agent_checkpoint(tmp_path / "ck", agent)
    with pytest.raises(CheckpointError, match="num_actions"):
        load_agent_checkpoint(tmp_path / "ck", _agent(env32, size=32))
    other = PixelDQNAgent(SuctionNet("lite", heightmap_size=H, lite_width=8, lite_stride=2),
                          action_spec=env.action_spec)
    with pytest.raises(CheckpointError, match="network does not match"):
        load_agent_checkpoint(tmp_path / "ck", other)
    with pytest.raises(CheckpointError, match="'sgd'"):
        load_agent_checkpoint(tmp_path / "ck", _agent(env, optimizer="adam"))


def test_round_trip_bitwise_and_trajectory_continues(tmp_path):
    env = fake_suction_env(H)
    # uninterrupted reference: 8 steps
    _seed(123)
    ref = _agent(env)
    _seed(123)
    full = _steps(ref, env, 0, 8)

    # interrupted run: 4 steps, checkpoint, fresh process-like state, 4 more
    _seed(123)
    first = _agent(env)
    _seed(123)
    part1 = _steps(first, env, 0, 4)
    save_agent_checkpoint(tmp_path / "ck", first, extra={"episode": 7})
    _seed(999)  # scramble the RNGs: the checkpoint must restore them
    random.seed(5)
    resumed = _agent(env)
    assert not all(torch.equal(a, b) for a, b in
                   zip(resumed.net.parameters(), first.net.parameters(), strict=True))
    extra = load_agent_checkpoint(tmp_path / "ck", resumed)
    assert extra == {"episode": 7}
    for (k, a), b in zip(first.loss_module.state_dict().items(),
                         resumed.loss_module.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert resumed.step == 4 and resumed.epsilon == first.epsilon
    assert resumed.target_updater.counter == first.target_updater.counter
    assert len(resumed.replay_buffer) == 4
    part2 = _steps(resumed, env, 4, 8)
    assert part1 + part2 == full  # same actions and bitwise-equal losses
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["replay-00000004", "state.pt"]
    # saving again replaces the replay folder
    save_agent_checkpoint(tmp_path / "ck", resumed)
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["replay-00000008", "state.pt"]


def test_memmap_agent_checkpoint(tmp_path):
    env = fake_suction_env(H)
    agent = _agent(env, storage="memmap", storage_dir=tmp_path / "rb")
    _steps(agent, env, 0, 3)
    save_agent_checkpoint(tmp_path / "ck", agent)
    other = _agent(env, storage="memmap", storage_dir=tmp_path / "rb2")
    load_agent_checkpoint(tmp_path / "ck", other)
    assert len(other.replay_buffer) == 3
    assert torch.equal(other.replay_buffer[torch.arange(3)]["color_heightmap"],
                       agent.replay_buffer[torch.arange(3)]["color_heightmap"])


def test_checkpoint_before_any_transition(tmp_path):
    env = fake_suction_env(H)
    agent = _agent(env)
    save_agent_checkpoint(tmp_path / "ck", agent)
    other = _agent(env)
    _steps(other, env, 0, 2)  # has data; loading the empty checkpoint must empty it
    load_agent_checkpoint(tmp_path / "ck", other)
    assert len(other.replay_buffer) == 0 and other.step == 0
    with pytest.raises(RuntimeError, match="add"):
        other.backward()

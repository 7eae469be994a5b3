"""Resume integrity: no pickle ever runs, checksums catch corruption, bad LATEST falls back."""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path

import pytest
import torch

from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.experiments.run_checkpoint import MANIFEST, CheckpointFallbackWarning
from csar_torchrl.modules import SuctionNet
from csar_torchrl.training import (
    AgentConfig,
    CheckpointError,
    PixelDQNAgent,
    file_digests,
    load_agent_checkpoint,
    load_checkpoint,
    save_agent_checkpoint,
    save_checkpoint,
)
from tests.fake_backend import fake_suction_env

H = 8


def _agent(env):
    torch.manual_seed(0)
    net = SuctionNet("lite", heightmap_size=H, lite_width=4, lite_stride=2)
    return PixelDQNAgent(net, action_spec=env.action_spec, config=AgentConfig(
        batch_size=2, replay_capacity=16, annealing_num_steps=5))


def _play(agent, env, n):
    td = env.reset()
    for _ in range(n):
        td = env.step(agent.act(td))
        agent.add(td)
        agent.train_step()
        td = env.reset()


@pytest.fixture
def env():
    return fake_suction_env(H, num_objects=2, cube_px=2)


def _malicious_pickle(marker: Path) -> bytes:
    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    return pickle.dumps(Boom())


def _rewrite_manifest(folder: Path) -> None:
    """What an attacker who edits the files would also do: make the checksums match again."""
    entry = json.loads((folder / MANIFEST).read_text())
    entry["files"] = file_digests(folder, exclude=(MANIFEST,))
    (folder / MANIFEST).write_text(json.dumps(entry))


def _checkpoints(tmp_path, env, steps=(5, 10)):
    agents = [_agent(env), _agent(env)]
    ck = RunCheckpointer(tmp_path / "checkpoints", keep=3)
    for step in steps:
        _play(agents[0], env, 3)
        _play(agents[1], env, 2)
        ck.save(step, {"w": torch.full((3,), float(step))}, agents)
    return ck, agents


def test_planted_pickles_in_every_checkpoint_file_never_execute(tmp_path, env):
    marker = tmp_path / "PWNED"
    blob = _malicious_pickle(marker)
    ck, _ = _checkpoints(tmp_path, env, steps=(5,))
    folder = ck.latest()
    # (a) pickles next to the real files, where TorchRL's loads would read prefetch.pkl; the
    # manifest is rewritten to list them, so nothing stops a loader that reads them
    for sub in (folder, folder / "replay_0", folder / "replay_1", folder / "replay_0/storage",
                folder / "replay_0/sampler"):
        for name in ("prefetch.pkl", "transform.t", "storage.pkl", "meta.json"):
            if not (sub / name).exists():
                (sub / name).write_bytes(blob)
    _rewrite_manifest(folder)
    fresh = [_agent(env), _agent(env)]
    state = RunCheckpointer(ck.directory).load(fresh)
    assert state["step"] == 5 and len(fresh[0].replay_buffer) == 3
    assert not marker.exists(), "a planted pickle was executed while resuming"
    # (b) every file of the checkpoint in turn replaced by the pickle (manifest matching)
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST)
    assert len(files) > 10
    for path in files:
        original = path.read_bytes()
        path.write_bytes(blob)
        _rewrite_manifest(folder)
        try:
            RunCheckpointer(ck.directory).load(fresh, folder)
        except (CheckpointError, FileNotFoundError):
            pass  # refusing is fine; running the pickle is not
        assert not marker.exists(), f"planted pickle in {path.relative_to(folder)} was executed"
        path.write_bytes(original)
    # (c) the manifest itself replaced by the pickle
    (folder / MANIFEST).write_bytes(blob)
    with pytest.raises(CheckpointError, match="MANIFEST.json"):
        RunCheckpointer(ck.directory).load(fresh, folder)
    assert not marker.exists()


def test_planted_prefetch_pickle_in_agent_checkpoint_never_executes(tmp_path, env):
    marker = tmp_path / "PWNED"
    agent = _agent(env)
    _play(agent, env, 3)
    save_agent_checkpoint(tmp_path / "ckpt", agent)
    replay = tmp_path / "ckpt" / load_checkpoint(tmp_path / "ckpt" / "state.pt")["replay"]
    (replay / "prefetch.pkl").write_bytes(_malicious_pickle(marker))
    other = _agent(env)
    load_agent_checkpoint(tmp_path / "ckpt", other)
    assert len(other.replay_buffer) == 3 and not marker.exists()


def _tensor_data_offset(path: Path) -> int:
    """File offset of the largest tensor's bytes inside a torch zip checkpoint."""
    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    raw = path.read_bytes()
    name_len = int.from_bytes(raw[info.header_offset + 26: info.header_offset + 28], "little")
    extra_len = int.from_bytes(raw[info.header_offset + 28: info.header_offset + 30], "little")
    return info.header_offset + 30 + name_len + extra_len + info.file_size // 2


def _flip(path: Path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0x04
    path.write_bytes(bytes(raw))


def test_bit_flip_in_a_checkpoint_file_is_detected(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"w": torch.zeros(1000), "step": 3})
    _flip(path, _tensor_data_offset(path))  # torch.load alone returns the flipped value
    with pytest.raises(CheckpointError, match=rf"{path}.*sha256"):
        load_checkpoint(path)


def test_bit_flip_or_truncated_replay_falls_back_to_previous_checkpoint(tmp_path, env):
    ck, _ = _checkpoints(tmp_path, env)
    newest = ck.path(10)
    # a flipped bit in the newest checkpoint's state.pt tensor data
    state = newest / "state.pt"
    original = state.read_bytes()
    _flip(state, _tensor_data_offset(state))
    with pytest.warns(CheckpointFallbackWarning, match=r"state\.pt.*sha256.*step_000005"):
        assert RunCheckpointer(ck.directory).latest() == ck.path(5)
    state.write_bytes(original)
    # a truncated replay memmap (data file) of agent 1
    data = max((newest / "replay_1" / "storage").iterdir(), key=lambda p: p.stat().st_size)
    data.write_bytes(data.read_bytes()[:-7])
    fresh = [_agent(env), _agent(env)]
    with pytest.warns(CheckpointFallbackWarning, match=rf"{data.name}.*sha256.*step_000005"):
        loaded = RunCheckpointer(ck.directory).load(fresh)
    assert loaded["step"] == 5 and torch.equal(loaded["w"], torch.full((3,), 5.0))
    # naming the corrupted folder explicitly is an error naming the file (no silent fallback)
    with pytest.raises(CheckpointError, match=rf"{data}.*sha256"):
        RunCheckpointer(ck.directory).load(fresh, newest)
    # the agent-level checkpoint (pretrain_sim's) checks its replay files too
    agent = _agent(env)
    _play(agent, env, 2)
    save_agent_checkpoint(tmp_path / "single", agent)
    name = load_checkpoint(tmp_path / "single" / "state.pt")["replay"]
    index = tmp_path / "single" / name / "replay.json"
    index.write_text(index.read_text().replace('"len": 2', '"len": 1'))
    with pytest.raises(CheckpointError, match=rf"{index}.*sha256"):
        load_agent_checkpoint(tmp_path / "single", _agent(env))


@pytest.mark.parametrize("content", ["step_000099", "\x00\xffgarbage", "../../../etc",
                                     "step_000010/../../x", None])
def test_dangling_or_garbage_latest_falls_back_with_warning(tmp_path, env, content):
    ck, _ = _checkpoints(tmp_path, env)
    latest = ck.directory / "LATEST"
    if content is None:
        latest.unlink()
    else:
        latest.write_bytes(content.encode("latin-1"))
    with pytest.warns(CheckpointFallbackWarning, match="falling back to .*step_000010"):
        assert RunCheckpointer(ck.directory).latest_step() == 10


def test_no_usable_checkpoint_is_an_error_not_a_restart_from_zero(tmp_path, env):
    ck, _ = _checkpoints(tmp_path, env)
    for step in (5, 10):
        (ck.path(step) / "state.pt").write_bytes(b"torn")
    with pytest.raises(CheckpointError, match=r"no checkpoint .* passes its checks"):
        RunCheckpointer(ck.directory).latest_step()
    empty = RunCheckpointer(tmp_path / "empty")
    assert empty.latest() is None and empty.latest_step() is None


# ---------------------------------------------------------------- malformed manifests (D4)
_DIGITS = "1" + "0" * 5000


@pytest.mark.parametrize("manifest", [
    "[" * 100000,                                   # deeper than the JSON parser's stack
    '{"format": "csar_torchrl-run-checkpoint", "step": ' + _DIGITS + ', "files": {}}',
    "\xff\xfe not utf-8",
    "{" + '"a": 1, ' * 300000 + "}",              # over the size bound
    '{"format": "csar_torchrl-run-checkpoint", "step": 7, "files": {"state.pt": "x"}}',
])
def test_a_malformed_newest_manifest_falls_back_to_the_previous_checkpoint(tmp_path, env,
                                                                        manifest):
    ck, _ = _checkpoints(tmp_path, env)
    (ck.path(10) / MANIFEST).write_bytes(manifest.encode("utf-8", "surrogateescape")
                                         if manifest[0] != "\xff" else b"\xff\xfe not utf-8")
    with pytest.warns(CheckpointFallbackWarning, match="falling back to .*step_000005"):
        assert RunCheckpointer(ck.directory).latest_step() == 5
    state = RunCheckpointer(ck.directory).load([_agent(env), _agent(env)])
    assert torch.equal(state["w"], torch.full((3,), 5.0))


def test_a_huge_step_in_latest_or_a_folder_name_is_not_a_checkpoint(tmp_path, env):
    ck, _ = _checkpoints(tmp_path, env)
    (ck.directory / f"step_{_DIGITS[:240]}").mkdir()  # a file name holds at most 255 bytes
    (ck.directory / "LATEST").write_text(f"step_{_DIGITS}")
    with pytest.warns(CheckpointFallbackWarning, match="not a checkpoint name"):
        assert RunCheckpointer(ck.directory).latest_step() == 10


# ---------------------------------------------------------------- symbolic links (D5)
def test_a_step_folder_linked_to_another_run_is_refused(tmp_path, env):
    ck, _ = _checkpoints(tmp_path / "a", env, steps=(5, 10))
    other, _ = _checkpoints(tmp_path / "b", env, steps=(20,))
    (ck.directory / "step_000020").symlink_to(other.path(20), target_is_directory=True)
    (ck.directory / "LATEST").write_text("step_000020")
    with pytest.warns(CheckpointFallbackWarning, match="symbolic link.*falling back to "
                                                       ".*step_000010"):
        assert RunCheckpointer(ck.directory).latest_step() == 10
    with pytest.raises(CheckpointError, match="symbolic link"):
        RunCheckpointer(ck.directory).load([_agent(env), _agent(env)],
                                           folder=ck.directory / "step_000020")
    # only a link left: an error, never a silent load of the other run
    for step in (5, 10):
        (ck.path(step) / "state.pt").write_bytes(b"torn")
    with pytest.raises(CheckpointError, match="symbolic link"):
        RunCheckpointer(ck.directory).latest_step()


def test_a_file_linked_to_another_run_is_refused_even_with_a_matching_manifest(tmp_path, env):
    ck, _ = _checkpoints(tmp_path / "a", env, steps=(5, 10))
    other, _ = _checkpoints(tmp_path / "b", env, steps=(10,))
    state = ck.path(10) / "state.pt"
    state.unlink()
    state.symlink_to(other.path(10) / "state.pt")
    _rewrite_manifest(ck.path(10))  # the checksums match the linked file
    with pytest.warns(CheckpointFallbackWarning, match="symbolic link"):
        assert RunCheckpointer(ck.directory).latest_step() == 5
    replay = ck.path(5) / "replay_0"
    os.rename(replay, tmp_path / "moved_replay")
    replay.symlink_to(tmp_path / "moved_replay", target_is_directory=True)
    with pytest.raises(CheckpointError, match="symbolic link"):
        RunCheckpointer(ck.directory).verify(ck.path(5))

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from csar_torchrl.data import (
    ReplayDumpError,
    dump_replay_atomic,
    load_replay_dump,
    make_replay_buffer,
)

H = 8


def _transition(i, mask=False):
    def obs():
        o = dict(color_heightmap=torch.full((3, H, H), i % 256, dtype=torch.uint8),
                 depth_heightmap=torch.full((1, H, H), 0.001 * i))
        if mask:
            o["action_mask"] = torch.ones(H * H, dtype=torch.bool)
        return o
    f = torch.zeros(1, dtype=torch.bool)
    return TensorDict(**obs(), action=torch.tensor(i % (H * H)), action_value=torch.zeros(H * H),
                      next=TensorDict(**obs(), reward=torch.tensor([float(i)]), done=f,
                                      terminated=f.clone(), truncated=f.clone(),
                                      suction_success=f.clone()))


def test_replay_transform_stores_compactly_and_samples_float32():
    rb = make_replay_buffer(capacity=4, batch_size=1)
    raw = _transition(5, mask=True)
    i = rb.add(raw)
    stored = rb.storage[i]  # what is kept, before the sampling transform
    assert stored["color_heightmap"].dtype == torch.uint8
    assert stored["depth_heightmap"].dtype == torch.float16
    assert stored["next", "depth_heightmap"].dtype == torch.float16
    assert stored["action"].dtype == torch.int64
    assert stored["action_mask"].dtype == torch.bool
    assert "action_value" not in stored.keys()
    assert ("next", "truncated") not in stored.keys(True)
    for back in (rb[i], rb.sample()[0]):
        assert back["depth_heightmap"].dtype == torch.float32
        torch.testing.assert_close(back["depth_heightmap"], torch.full((1, H, H), 0.005),
                                   atol=1e-5, rtol=0)
    # the caller's transition is not modified
    assert raw["depth_heightmap"].dtype == torch.float32 and "action_value" in raw.keys()
    # no termination flag: taken from done
    no_term = _transition(2)
    del no_term["next", "terminated"]
    no_term["next", "done"] = torch.ones(1, dtype=torch.bool)
    assert bool(rb[rb.add(no_term)]["next", "terminated"])
    with pytest.raises(ValueError, match="lacks"):
        rb.add(_transition(1).exclude("next"))
    bad = _transition(1)
    bad["color_heightmap"] = bad["color_heightmap"].float()
    with pytest.raises(ValueError, match="uint8"):
        rb.add(bad)


@pytest.mark.parametrize("storage", ["tensor", "memmap"])
def test_round_trip_with_priorities(storage, tmp_path):
    rb = make_replay_buffer(capacity=16, batch_size=4, storage=storage,
                            storage_dir=tmp_path / "scratch" if storage == "memmap" else None)
    for i in range(10):
        rb.add(_transition(i))
    assert len(rb) == 10
    sample = rb.sample()
    assert "priority_weight" in sample.keys() and "index" in sample.keys()
    # the loss writes td_error; update priorities and check the sum tree changed
    idx = torch.tensor([2, 7])
    batch = rb[idx]
    batch["index"] = idx
    batch["td_error"] = torch.tensor([[100.0], [0.0]])
    rb.update_tensordict_priority(batch)
    sampler = rb._sampler
    p = [sampler._sum_tree[i] for i in range(10)]
    assert p[2] > p[0] > p[7]  # high TD error -> high priority, zero -> ~eps priority
    # prioritised: index 2 now dominates sampling
    counts = torch.bincount(rb.sample(400)["index"], minlength=16)
    assert counts[2] > 200
    # dump / load (pickle-free) into a fresh buffer of the same kind
    dump_replay_atomic(rb, tmp_path / "dump")
    rb2 = make_replay_buffer(capacity=16, batch_size=4, storage=storage,
                             storage_dir=tmp_path / "scratch2" if storage == "memmap" else None)
    load_replay_dump(rb2, tmp_path / "dump")
    assert len(rb2) == 10
    assert [rb2._sampler._sum_tree[i] for i in range(10)] == p
    got, want = rb2[torch.arange(10)], rb[torch.arange(10)]
    assert torch.equal(got["depth_heightmap"], want["depth_heightmap"])
    assert torch.equal(got["next", "reward"], want["next", "reward"])


def test_fifo_capacity_and_bad_args():
    rb = make_replay_buffer(capacity=4, batch_size=2, prioritized=False)
    for i in range(6):
        rb.add(_transition(i))
    assert len(rb) == 4
    assert sorted(rb[torch.arange(4)]["next", "reward"].flatten().tolist()) == [2, 3, 4, 5]
    with pytest.raises(ValueError, match="'tensor' or 'memmap'"):
        make_replay_buffer(capacity=4, batch_size=2, storage="disk")
    with pytest.raises(ValueError, match=">= 1"):
        make_replay_buffer(capacity=0, batch_size=2)


def test_atomic_dump_of_empty_and_full_buffers(tmp_path):
    rb = make_replay_buffer(capacity=8, batch_size=2)
    dump_replay_atomic(rb, tmp_path / "replay")
    full = make_replay_buffer(capacity=8, batch_size=2)
    full.add(_transition(7))
    load_replay_dump(full, tmp_path / "replay")  # an empty dump empties the buffer
    assert len(full) == 0
    for i in range(3):
        rb.add(_transition(i))
    dump_replay_atomic(rb, tmp_path / "replay")  # replaces the old dump
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay"]  # no temp folders left
    rb2 = make_replay_buffer(capacity=8, batch_size=2)
    load_replay_dump(rb2, tmp_path / "replay")
    assert len(rb2) == 3


def test_wrapped_buffer_resumes_writing_and_sampling_identically(tmp_path):
    rb = make_replay_buffer(capacity=4, batch_size=3)
    for i in range(6):  # wraps: slots hold 4, 5, 2, 3 and the writer points at slot 2
        rb.add(_transition(i))
    dump_replay_atomic(rb, tmp_path / "replay")
    rb2 = make_replay_buffer(capacity=4, batch_size=3)
    load_replay_dump(rb2, tmp_path / "replay")
    for buf in (rb, rb2):
        buf.add(_transition(6))
    assert torch.equal(rb[:]["next", "reward"], rb2[:]["next", "reward"])
    assert rb2[:]["next", "reward"].flatten().tolist() == [4.0, 5.0, 6.0, 3.0]
    draws = []
    for buf in (rb, rb2):
        torch.manual_seed(3)
        np.random.seed(3)  # PrioritizedSampler draws from NumPy's global RNG on CPU
        draws.append(buf.sample()["index"].tolist())
    assert draws[0] == draws[1]


def _plant_pickles(folder, marker):
    """A pickle whose loading creates ``marker``, written as prefetch.pkl, x.pkl and every file."""
    import os
    import pickle

    class Boom:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    blob = pickle.dumps(Boom())
    for name in ("prefetch.pkl", "storage/x.pkl", "pickle.pkl"):
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(blob)
    return blob


def test_planted_pickles_never_execute(tmp_path):
    marker = tmp_path / "PWNED"
    rb = make_replay_buffer(capacity=8, batch_size=2)
    for i in range(3):
        rb.add(_transition(i))
    # (a) our dump with pickles next to its files: loads, executes nothing
    dump_replay_atomic(rb, tmp_path / "ours")
    _plant_pickles(tmp_path / "ours", marker)
    rb2 = make_replay_buffer(capacity=8, batch_size=2)
    load_replay_dump(rb2, tmp_path / "ours")
    assert len(rb2) == 3 and not marker.exists()
    # (b) every data / sampler file replaced by the pickle: refused, executes nothing
    blob = _plant_pickles(tmp_path / "ours", marker)
    for f in (tmp_path / "ours").rglob("*"):
        if f.is_file() and f.name != "replay.json":
            f.write_bytes(blob)
    with pytest.raises(ReplayDumpError, match="bytes"):
        load_replay_dump(make_replay_buffer(capacity=8, batch_size=2), tmp_path / "ours")
    assert not marker.exists()
    # (c) a TorchRL ReplayBuffer.dumps folder with a planted prefetch.pkl (what rb.loads would
    # unpickle) is refused with the reason
    rb.dumps(tmp_path / "torchrl")
    _plant_pickles(tmp_path / "torchrl", marker)
    with pytest.raises(ReplayDumpError, match="pickle.load"):
        load_replay_dump(make_replay_buffer(capacity=8, batch_size=2), tmp_path / "torchrl")
    assert not marker.exists()


def test_truncated_or_tampered_dump_gives_clear_error(tmp_path):
    import json

    rb = make_replay_buffer(capacity=8, batch_size=2)
    for i in range(3):
        rb.add(_transition(i))
    dump_replay_atomic(rb, tmp_path / "replay")
    index = json.loads((tmp_path / "replay" / "replay.json").read_text())
    data = tmp_path / "replay" / index["fields"][0]["file"]
    data.write_bytes(data.read_bytes()[:-1])
    with pytest.raises(ReplayDumpError, match=f"{data}.*truncated"):
        load_replay_dump(make_replay_buffer(capacity=8, batch_size=2), tmp_path / "replay")
    index["fields"][0]["file"] = "../../etc/passwd"
    (tmp_path / "replay" / "replay.json").write_text(json.dumps(index))
    with pytest.raises(ReplayDumpError, match="not a plain relative path"):
        load_replay_dump(make_replay_buffer(capacity=8, batch_size=2), tmp_path / "replay")
    with pytest.raises(ReplayDumpError, match="capacity"):
        dump_replay_atomic(rb, tmp_path / "ok")
        load_replay_dump(make_replay_buffer(capacity=16, batch_size=2), tmp_path / "ok")


@pytest.mark.parametrize("index", ["[" * 100000, '{"version": 1' + "0" * 5000 + "}", "\udcff"])
def test_a_malformed_replay_index_is_a_replay_dump_error(tmp_path, index):
    rb = make_replay_buffer(capacity=8, batch_size=2)
    rb.add(_transition(0))
    dump_replay_atomic(rb, tmp_path / "replay")
    (tmp_path / "replay" / "replay.json").write_bytes(index.encode("utf-8", "surrogateescape"))
    with pytest.raises(ReplayDumpError, match="not a valid replay index"):
        load_replay_dump(make_replay_buffer(capacity=8, batch_size=2), tmp_path / "replay")

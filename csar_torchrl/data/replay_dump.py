"""Pickle-free, atomic dumps of a replay buffer (storage, priorities, writer position).

TorchRL's ``ReplayBuffer.dumps`` writes ``prefetch.pkl``, which ``loads`` reads with
``pickle.load``, and stores the data with ``TensorDict.memmap``, whose ``load_memmap`` imports
classes named in ``meta.json`` and can read pickled sidecars: loading such a folder from an
untrusted source executes code. The format here holds raw little-endian tensor bytes, JSON and
TorchRL's own JSON + raw-array sampler / writer files, and is read without any pickle.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import IO, Any

import torch
from tensordict import TensorDict
from torchrl.data import PrioritizedSampler, RandomSampler, TensorDictReplayBuffer

from csar_torchrl.atomic_io import fsync_dir, fsync_tree
from csar_torchrl.json_files import read_json

__all__ = ["ReplayDumpError", "dump_replay_atomic", "load_replay_dump"]

REPLAY_FORMAT = "csar_torchrl-replay"
REPLAY_FORMAT_VERSION = 2
REPLAY_INDEX = "replay.json"
_CHUNK_ROWS = 256
_DTYPES = {
    str(dt).removeprefix("torch."): dt
    for dt in (torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64,
               torch.float16, torch.bfloat16, torch.float32, torch.float64)
}


class ReplayDumpError(ValueError):
    """A replay dump is missing, truncated, in an unsupported format, or does not fit the buffer."""


def _key_name(key: str | tuple[str, ...]) -> list[str]:
    return [key] if isinstance(key, str) else list(key)


def _field_file(folder: Path, rel: Any) -> Path:
    """``folder / rel`` for a relative name from the index, refusing paths that leave the dump."""
    if not isinstance(rel, str) or not rel or os.path.isabs(rel) or ".." in Path(rel).parts:
        raise ReplayDumpError(
            f"{folder / REPLAY_INDEX} names the data file {rel!r}, which is not a plain relative "
            "path inside the dump; the dump was not written by dump_replay_atomic — delete it."
        )
    return folder / rel


def _write_rows(f: IO[bytes], rows: torch.Tensor) -> None:
    data = rows.detach().to("cpu").contiguous().reshape(-1).view(torch.uint8).numpy()
    f.write(memoryview(data))


def _write_storage(buffer: TensorDictReplayBuffer, folder: Path, n: int) -> list[dict[str, Any]]:
    """Writes storage rows ``0..n-1`` of every leaf as raw bytes; returns the field index."""
    storage = buffer.storage
    first = storage.get(torch.arange(min(n, 1)))
    keys = sorted(first.keys(True, True), key=lambda k: _key_name(k))
    (folder / "storage").mkdir()
    fields, files = [], []
    for i, key in enumerate(keys):
        leaf = first.get(key)
        fields.append({"key": _key_name(key), "dtype": str(leaf.dtype).removeprefix("torch."),
                       "shape": [n, *leaf.shape[1:]], "file": f"storage/{i}.bin"})
        if fields[-1]["dtype"] not in _DTYPES:
            raise ReplayDumpError(f"replay key {key!r} has dtype {leaf.dtype}, which replay "
                                  f"dumps do not support (supported: {sorted(_DTYPES)}).")
        files.append(open(folder / fields[-1]["file"], "wb"))  # noqa: SIM115 - closed below
    try:
        for lo in range(0, n, _CHUNK_ROWS):
            chunk = storage.get(torch.arange(lo, min(n, lo + _CHUNK_ROWS)))
            for key, f in zip(keys, files, strict=True):
                _write_rows(f, chunk.get(key))
    finally:
        for f in files:
            f.close()
    return fields


def _read_storage(folder: Path, index: dict[str, Any]) -> TensorDict:
    n = index["len"]
    out = TensorDict({}, batch_size=[n])
    for field in index["fields"]:
        path = _field_file(folder, field.get("file"))
        dtype = _DTYPES.get(field.get("dtype"))
        shape = field.get("shape")
        if (dtype is None or not isinstance(shape, list) or not shape or shape[0] != n
                or not all(isinstance(d, int) and d >= 0 for d in shape)):
            raise ReplayDumpError(
                f"{folder / REPLAY_INDEX} describes field {field.get('key')!r} as dtype "
                f"{field.get('dtype')!r}, shape {shape!r}; expected one of {sorted(_DTYPES)} and "
                f"a shape starting with len={n}. The index is corrupted — delete the dump."
            )
        numel = math.prod(shape)
        expected = numel * dtype.itemsize
        size = path.stat().st_size if path.is_file() else None
        if size != expected:
            raise ReplayDumpError(
                f"replay data file {path} is {'missing' if size is None else f'{size} bytes'}, "
                f"expected {expected} bytes ({shape} x {dtype}): the dump is truncated or "
                "corrupted — resume from another checkpoint or delete this one."
            )
        data = torch.from_file(str(path), shared=False, size=numel, dtype=dtype) if numel \
            else torch.empty(0, dtype=dtype)
        out.set(tuple(field["key"]), data.reshape(shape))
    return out


def _sampler_kind(buffer: TensorDictReplayBuffer) -> str:
    sampler = buffer.sampler
    if isinstance(sampler, PrioritizedSampler):
        return "prioritized"
    if isinstance(sampler, RandomSampler):
        return "random"
    raise ReplayDumpError(
        f"replay dumps support PrioritizedSampler and RandomSampler, not "
        f"{type(sampler).__name__}; build the buffer with make_replay_buffer()."
    )


def dump_replay_atomic(buffer: TensorDictReplayBuffer, path: str | os.PathLike) -> None:
    """Writes the buffer (storage, priorities, writer position) to the folder ``path``, atomically.

    The dump is pickle-free (raw tensor bytes + JSON, see :func:`load_replay_dump`). It is written
    into a temporary sibling folder which then replaces ``path`` (the old dump is moved aside,
    the new one renamed in, then the old one removed): a crash leaves either the old dump or the
    new one at ``path``, never a half-written one.

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from csar_torchrl.data import dump_replay_atomic, load_replay_dump, make_replay_buffer
        >>> rb = make_replay_buffer(capacity=8, batch_size=2)
        >>> obs = dict(color_heightmap=torch.zeros(3, 3, 4, 4, dtype=torch.uint8),
        ...            depth_heightmap=torch.zeros(3, 1, 4, 4))
        >>> done = torch.zeros(3, 1, dtype=torch.bool)
        >>> _ = rb.extend(TensorDict(**obs, action=torch.arange(3), next=TensorDict(
        ...     **obs, reward=torch.ones(3, 1), done=done, batch_size=[3]), batch_size=[3]))
        >>> path = tempfile.mkdtemp() + "/replay"
        >>> dump_replay_atomic(rb, path)
        >>> rb2 = make_replay_buffer(capacity=8, batch_size=2)
        >>> load_replay_dump(rb2, path)
        >>> rb2[:]["action"]
        tensor([0, 1, 2])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kind = _sampler_kind(buffer)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        n = len(buffer)
        writer = buffer.writer.state_dict()
        index: dict[str, Any] = {
            "format": REPLAY_FORMAT, "version": REPLAY_FORMAT_VERSION, "len": n,
            "capacity": int(buffer.storage.max_size), "sampler": kind,
            "cursor": int(writer.get("_cursor", n)),
            "write_count": int(writer.get("_write_count", n)), "fields": [],
        }
        if n:
            index["fields"] = _write_storage(buffer, tmp, n)
            if kind == "prioritized":
                buffer.sampler.dumps(tmp / "sampler")  # TorchRL's JSON + raw float64 trees
        (tmp / REPLAY_INDEX).write_text(json.dumps(index, indent=1))
        fsync_tree(tmp)
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(path.parent)


def _read_index(path: Path) -> dict[str, Any]:
    index_file = path / REPLAY_INDEX
    if not index_file.is_file():
        if (path / "prefetch.pkl").exists() or (path / "buffer_metadata.json").exists():
            raise ReplayDumpError(
                f"{path} is a TorchRL ReplayBuffer.dumps folder: loading it runs pickle.load on "
                "its prefetch.pkl (and tensordict's load_memmap), which executes code from the "
                "folder, so csar_torchrl does not read it. Start a new run, or — only if you "
                "trust its source — load it yourself with buffer.loads(path)."
            )
        raise ReplayDumpError(f"no replay dump at {path} (no {REPLAY_INDEX}); was it written by "
                              "dump_replay_atomic()?")
    index = read_json(index_file, what="replay index (delete the dump or resume from another "
                      "checkpoint)", error=ReplayDumpError)
    if not isinstance(index, dict) or index.get("format") != REPLAY_FORMAT:
        raise ReplayDumpError(f"{index_file} is not a csar_torchrl replay index; pass a folder "
                              "written by dump_replay_atomic().")
    if index.get("version") != REPLAY_FORMAT_VERSION:
        raise ReplayDumpError(
            f"{index_file} has replay format version {index.get('version')!r}, this code reads "
            f"version {REPLAY_FORMAT_VERSION}; use the matching csar_torchrl version."
        )
    for key in ("len", "capacity", "cursor", "write_count"):
        if not isinstance(index.get(key), int) or index[key] < 0:
            raise ReplayDumpError(f"{index_file}: {key!r} must be an integer >= 0, got "
                                  f"{index.get(key)!r}; the index is corrupted.")
    if not isinstance(index.get("fields"), list):
        raise ReplayDumpError(f"{index_file}: 'fields' must be a list; the index is corrupted.")
    return index


def load_replay_dump(buffer: TensorDictReplayBuffer, path: str | os.PathLike) -> None:
    """Loads a folder written by :func:`dump_replay_atomic` into ``buffer`` (replacing its content).

    Nothing is unpickled: the index is JSON, the data raw bytes of the dtypes and shapes the
    index names (each file's size is checked first), the sampler's trees TorchRL's JSON + raw
    float64 files. A folder written by TorchRL's ``ReplayBuffer.dumps`` is refused.

    Raises:
        ReplayDumpError: missing, truncated or foreign dump, or one of another buffer type or
            capacity.
    """
    path = Path(path)
    index = _read_index(path)
    kind = _sampler_kind(buffer)
    capacity = int(buffer.storage.max_size)
    if index["capacity"] != capacity or index["sampler"] != kind:
        raise ReplayDumpError(
            f"replay dump at {path} holds a {index['sampler']!r} buffer of capacity "
            f"{index['capacity']}, this buffer is {kind!r} with capacity {capacity}; build the "
            "agent with the same replay_capacity and prioritized settings."
        )
    if index["len"] > capacity:
        raise ReplayDumpError(f"{path / REPLAY_INDEX}: len {index['len']} > capacity "
                              f"{capacity}; the index is corrupted.")
    data = _read_storage(path, index) if index["len"] else None
    if len(buffer):
        buffer.empty()
    if data is not None:
        buffer.storage.set(torch.arange(index["len"]), data)
        if kind == "prioritized":
            try:
                buffer.sampler.loads(path / "sampler")
            except (OSError, KeyError, TypeError, ValueError, RuntimeError) as err:
                raise ReplayDumpError(
                    f"the sampler state in {path / 'sampler'} is missing or corrupted ({err!r}); "
                    "resume from another checkpoint or delete this one."
                ) from err
    buffer.writer.load_state_dict({"_cursor": index["cursor"] % capacity,
                                   "_write_count": index["write_count"]})

"""Atomic checkpoints and RNG-state capture.

``save_checkpoint`` writes a temporary file in the target folder, fsyncs it, then ``os.replace``s
it over the target (and fsyncs the folder): a crash leaves the old checkpoint or the new one,
never a torn file. ``load_checkpoint`` uses ``torch.load(weights_only=True)``, so a checkpoint can
hold tensors, numbers, strings, lists, tuples and dicts only (no pickled objects); RNG states are
stored as tensors for that reason.
"""

from __future__ import annotations

import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from csar_torchrl.atomic_io import atomic_write

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "capture_rng_state",
    "restore_rng_state",
    "save_agent_checkpoint",
    "load_agent_checkpoint",
]

FORMAT_VERSION = 1
_MAGIC = "csar_torchrl-checkpoint"


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupted, or does not match what loads it."""


def save_checkpoint(path: str | os.PathLike, obj: dict[str, Any]) -> Path:
    """Atomically saves ``obj`` (a dict of tensors / plain data) to ``path``.

    Examples:
        >>> import tempfile, torch
        >>> from csar_torchrl.training import load_checkpoint, save_checkpoint
        >>> path = save_checkpoint(tempfile.mkdtemp() + "/ckpt.pt", {"w": torch.ones(2)})
        >>> load_checkpoint(path)["w"]
        tensor([1., 1.])
    """
    if not isinstance(obj, dict):
        raise CheckpointError(f"save_checkpoint expects a dict, got {type(obj).__name__}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"__magic__": _MAGIC, "__format_version__": FORMAT_VERSION, **obj}
    return atomic_write(path, lambda f: torch.save(payload, f))


def load_checkpoint(
    path: str | os.PathLike, *, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Loads a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    Raises:
        CheckpointError: the file is missing, unreadable / corrupted, or not a csar_torchrl
            checkpoint of a supported format version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"no checkpoint at {path}; check the path, or start without resume."
        )
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises several types for torn / foreign files
        raise CheckpointError(
            f"checkpoint {path} is corrupted or not loadable with weights_only=True "
            f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}); delete it "
            "or resume from another checkpoint."
        ) from err
    if not isinstance(obj, dict) or obj.get("__magic__") != _MAGIC:
        raise CheckpointError(
            f"{path} is not a csar_torchrl checkpoint (no marker); pass a file written by "
            "save_checkpoint."
        )
    version = obj.get("__format_version__")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version}, this code reads version "
            f"{FORMAT_VERSION}; use the matching csar_torchrl version."
        )
    return {k: v for k, v in obj.items() if k not in ("__magic__", "__format_version__")}


def capture_rng_state() -> dict[str, Any]:
    """Python, NumPy and torch (CPU and CUDA) RNG states, as weights_only-loadable data."""
    py_version, py_state, py_gauss = random.getstate()
    np_state = np.random.get_state()
    state = {
        "python": {
            "version": py_version,
            "state": torch.tensor(py_state, dtype=torch.int64),
            "gauss": py_gauss,
        },
        "numpy": {
            "name": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Restores what :func:`capture_rng_state` captured."""
    try:
        py = state["python"]
        random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss"]))
        npst = state["numpy"]
        np.random.set_state(
            (
                npst["name"],
                npst["keys"].numpy().astype(np.uint32),
                npst["pos"],
                npst["has_gauss"],
                npst["cached_gaussian"],
            )
        )
        torch.set_rng_state(state["torch"])
    except (KeyError, TypeError, AttributeError) as err:
        raise CheckpointError(
            f"RNG state is malformed ({err!r}); pass the dict returned by capture_rng_state()."
        ) from err
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_agent_checkpoint(
    folder: str | os.PathLike, agent: Any, *, extra: dict[str, Any] | None = None,
    include_replay: bool = True,
) -> Path:
    """Saves an agent (``state_dict()`` + replay dump) with the RNG states into ``folder``.

    Layout: ``folder/state.pt`` (agent state, RNG, ``extra``) and ``folder/replay-<step>/``.
    The replay is dumped first into a fresh folder, then ``state.pt`` (naming that folder) is
    written atomically, then older replay folders are removed: after a crash at any point
    ``state.pt`` and the replay it names belong together.

    Examples:
        >>> import tempfile
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet
        >>> from csar_torchrl.training import PixelDQNAgent, save_agent_checkpoint
        >>> agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=16),
        ...                       action_spec=Categorical(256))
        >>> path = save_agent_checkpoint(tempfile.mkdtemp(), agent, extra={"episode": 3})
        >>> path.name
        'state.pt'
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    replay_name = None
    if include_replay:
        replay_name = f"replay-{int(agent.step):08d}"
        agent.dump_replay(folder / replay_name)
    path = save_checkpoint(
        folder / "state.pt",
        {"agent": agent.state_dict(), "rng": capture_rng_state(), "extra": extra or {},
         "replay": replay_name},
    )
    for old in folder.glob("replay-*"):
        if old.name != replay_name and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    return path


def load_agent_checkpoint(
    folder: str | os.PathLike, agent: Any, *, restore_rng: bool = True
) -> dict[str, Any]:
    """Loads what :func:`save_agent_checkpoint` wrote into ``agent`` (in place).

    Returns:
        the ``extra`` dict saved with it.

    Raises:
        CheckpointError: missing / corrupted files, or a checkpoint of another agent config.
    """
    folder = Path(folder)
    state = load_checkpoint(folder / "state.pt")
    for key in ("agent", "rng", "extra"):
        if key not in state:
            raise CheckpointError(
                f"{folder / 'state.pt'} lacks {key!r}: not written by save_agent_checkpoint."
            )
    agent.load_state_dict(state["agent"])
    if state.get("replay"):
        agent.load_replay(folder / state["replay"])
    if restore_rng:
        restore_rng_state(state["rng"])
    return state["extra"]

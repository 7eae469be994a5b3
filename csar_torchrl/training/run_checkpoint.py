"""Multi-agent checkpoints of a CSAR run, built on :mod:`csar_torchrl.training.checkpoint`.

A checkpoint is a folder ``checkpoints/step_000050/`` holding ``state.pt`` (every agent's nets,
targets, optimizer, epsilon and counters; the success history; the step; python / numpy / torch
RNG states) and one replay dump per agent (``replay_0/``, ...). It is written into a temporary
sibling folder, fsynced, then renamed into place, and only then does the ``LATEST`` pointer
(itself written to a temp file, fsynced and renamed) move to it: a SIGKILL at any moment leaves
the previous checkpoint intact and loadable.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from csar_torchrl.atomic_io import atomic_write, fsync_dir, fsync_tree
from csar_torchrl.training.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["RunCheckpointer"]

_LATEST = "LATEST"


class RunCheckpointer:
    """Saves and restores a whole run: state dict + one replay per agent, atomically.

    Args:
        directory: the run's ``checkpoints/`` folder (created if missing).

    Keyword Args:
        keep: how many most recent checkpoints to keep (older ones are deleted).

    Examples:
        >>> import tempfile
        >>> ck = RunCheckpointer(tempfile.mkdtemp())
        >>> ck.latest() is None
        True
    """

    def __init__(self, directory: str | os.PathLike, *, keep: int = 2) -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}.")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.keep = int(keep)

    @staticmethod
    def _name(step: int) -> str:
        return f"step_{int(step):06d}"

    def latest(self) -> Path | None:
        """Folder of the newest complete checkpoint, or ``None``."""
        ptr = self.directory / _LATEST
        if not ptr.is_file():
            return None
        folder = self.directory / ptr.read_text().strip()
        return folder if (folder / "state.pt").is_file() else None

    def latest_step(self) -> int | None:
        """Step of the newest complete checkpoint, or ``None``."""
        folder = self.latest()
        return None if folder is None else int(folder.name.split("_")[-1])

    def save(self, step: int, state: dict[str, Any], agents: list[Any]) -> Path:
        """Writes ``state`` and every agent's replay as checkpoint ``step``; returns its folder."""
        name = self._name(step)
        final = self.directory / name
        tmp = self.directory / f".tmp-{name}-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        save_checkpoint(tmp / "state.pt", {"step": int(step), **state})
        for k, agent in enumerate(agents):
            agent.dump_replay(tmp / f"replay_{k}")
        fsync_tree(tmp)
        if final.exists():  # the same step saved again (after a resume): replace it
            old = self.directory / f".old-{name}-{os.getpid()}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        fsync_dir(self.directory)
        atomic_write(self.directory / _LATEST, lambda f: f.write(name), binary=False)
        self._prune(keep_name=name)
        return final

    def _prune(self, keep_name: str) -> None:
        folders = sorted(p for p in self.directory.glob("step_*") if p.is_dir())
        stale = [p for p in folders if p.name != keep_name][: max(0, len(folders) - self.keep)]
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)
        for p in self.directory.glob(".tmp-*"):  # leftovers of a killed save
            if not p.name.endswith(f"-{os.getpid()}"):
                shutil.rmtree(p, ignore_errors=True)

    def load(self, agents: list[Any], folder: str | os.PathLike | None = None) -> dict[str, Any]:
        """Loads every agent's replay from ``folder`` (default: latest); returns the state dict.

        Nets and optimizers are in the returned state (``state["loop"]``); the caller restores
        them with ``CSARLoop.load_state_dict``.
        """
        folder = self.latest() if folder is None else Path(folder)
        if folder is None:
            raise FileNotFoundError(
                f"no checkpoint in {self.directory}; run without resume=true first, or point "
                "run_dir at a run folder that holds checkpoints/LATEST."
            )
        state = load_checkpoint(folder / "state.pt")
        for k, agent in enumerate(agents):
            replay = folder / f"replay_{k}"
            if not replay.exists():
                raise FileNotFoundError(
                    f"checkpoint {folder} has no {replay.name}/ for agent {k}; it was written by "
                    "a run with fewer agents — resume with the same strategy and num_sim."
                )
            agent.load_replay(replay)
        return state

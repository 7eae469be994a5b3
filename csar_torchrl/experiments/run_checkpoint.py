"""Multi-agent checkpoints of a CSAR run, built on :mod:`csar_torchrl.training.checkpoint`.

A checkpoint is a folder ``checkpoints/step_000050/`` holding ``state.pt`` (every agent's nets,
targets, optimizer, epsilon and counters; the success history; the step; python / numpy / torch
RNG states), one replay dump per agent (``replay_0/``, ...) and ``MANIFEST.json`` (the sha256 of
every other file). It is written into a temporary sibling folder, fsynced, then renamed into
place, and only then does the ``LATEST`` pointer (itself written to a temp file, fsynced and
renamed) move to it: a SIGKILL at any moment leaves the previous checkpoint intact and loadable.

Loading never unpickles (``state.pt`` with ``weights_only=True``, replays from raw bytes and
JSON) and checks every file against the manifest first. A ``LATEST`` that is missing, garbage,
or names a folder that is gone or fails its checks is not trusted: :meth:`RunCheckpointer.latest`
warns and falls back to the newest checkpoint that passes them. Every rank of a distributed run
uses the same logic on its own folder, so the ranks agree on the newest step they all hold.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import warnings
from pathlib import Path
from typing import Any

from csar_torchrl.atomic_io import atomic_write, fsync_dir, fsync_tree
from csar_torchrl.json_files import read_json
from csar_torchrl.training.checkpoint import (
    CheckpointError,
    file_digests,
    load_checkpoint,
    save_checkpoint,
    verify_file_digests,
)

__all__ = ["CheckpointFallbackWarning", "RunCheckpointer"]

_LATEST = "LATEST"
MANIFEST = "MANIFEST.json"
_MANIFEST_FORMAT = "csar_torchrl-run-checkpoint"
#: checkpoint folder names: ``step_`` and 6 to 12 ASCII digits (a step far past any run's
#: length, or a 5000-digit one, is not a checkpoint name)
_STEP_DIR = re.compile(r"step_([0-9]{6,12})")
#: the largest manifest read (a run's lists a few dozen files: a few kB)
MAX_MANIFEST_BYTES = 1 << 20
log = logging.getLogger(__name__)


class CheckpointFallbackWarning(UserWarning):
    """``LATEST`` could not be used; an older complete checkpoint is used instead."""


def _step_of(name: str) -> int | None:
    m = _STEP_DIR.fullmatch(name)
    return int(m.group(1)) if m else None


class RunCheckpointer:
    """Saves and restores a whole run: state dict + one replay per agent, atomically.

    Args:
        directory: the run's ``checkpoints/`` folder (created if missing).

    Keyword Args:
        keep: how many most recent checkpoints to keep (older ones are deleted).

    Examples:
        >>> import tempfile, torch
        >>> ck = RunCheckpointer(tempfile.mkdtemp())
        >>> ck.latest() is None
        True
        >>> folder = ck.save(5, {"w": torch.ones(2)}, agents=[])
        >>> ck.latest_step(), ck.load([])["w"]
        (5, tensor([1., 1.]))
    """

    def __init__(self, directory: str | os.PathLike, *, keep: int = 2) -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}.")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.keep = int(keep)
        self._verified: dict[Path, int] = {}  # folder -> manifest mtime_ns when it passed

    @staticmethod
    def _name(step: int) -> str:
        return f"step_{int(step):06d}"

    def path(self, step: int) -> Path:
        """The folder of checkpoint ``step`` (which may not exist)."""
        return self.directory / self._name(step)

    @staticmethod
    def path_step(folder: str | os.PathLike) -> int:
        """The step of a checkpoint folder (``step_000050`` -> 50)."""
        step = _step_of(Path(folder).name)
        if step is None:
            raise CheckpointError(f"{folder} is not a checkpoint folder (step_XXXXXX).")
        return step

    # ------------------------------------------------------------------ integrity
    def verify(self, folder: str | os.PathLike) -> None:
        """Checks that ``folder`` is a complete checkpoint whose files match its manifest.

        Raises:
            CheckpointError: naming the missing manifest / state or the file that changed.
        """
        folder = Path(folder)
        manifest = folder / MANIFEST
        if not (folder / "state.pt").is_file():
            raise CheckpointError(f"checkpoint {folder} has no state.pt: it is incomplete.")
        if not manifest.is_file():
            raise CheckpointError(f"checkpoint {folder} has no {MANIFEST} (incomplete, or "
                                  "written by an older csar_torchrl without checksums).")
        if folder.is_symlink():
            raise CheckpointError(
                f"checkpoint {folder} is a symbolic link (to {os.path.realpath(folder)}); a run "
                "resumes only from its own checkpoint folders. Copy the checkpoint in if you "
                "mean to continue from it, or remove the link."
            )
        if manifest.is_symlink():
            raise CheckpointError(f"{manifest} is a symbolic link; the checkpoint is not this "
                                  "run's own. Remove it or resume from another checkpoint.")
        stamp = manifest.stat().st_mtime_ns
        if self._verified.get(folder) == stamp:
            return
        entry = read_json(manifest, max_bytes=MAX_MANIFEST_BYTES, what="checkpoint manifest",
                          error=CheckpointError)
        if not isinstance(entry, dict) or entry.get("format") != _MANIFEST_FORMAT:
            raise CheckpointError(f"{manifest} is not a csar_torchrl checkpoint manifest.")
        step, name_step = entry.get("step"), _step_of(folder.name)
        if name_step is not None and (type(step) is not int or step != name_step):
            raise CheckpointError(
                f"{manifest} records step {str(step)[:40]!r} but the folder is {folder.name}; "
                "the checkpoint was renamed, copied from elsewhere or corrupted."
            )
        files = entry.get("files")
        if not isinstance(files, dict) or "state.pt" not in files:
            raise CheckpointError(f"{manifest} lists no state.pt; the checkpoint is corrupted.")
        verify_file_digests(folder, files)
        self._verified[folder] = stamp

    def _candidates(self) -> list[Path]:
        """Checkpoint folders, newest step first."""
        found = [(s, p) for p in self.directory.iterdir()
                 if (s := _step_of(p.name)) is not None and p.is_dir()]
        return [p for _, p in sorted(found, reverse=True)]

    def _pointer(self) -> tuple[Path | None, str | None]:
        """The folder ``LATEST`` names, or why it names none."""
        ptr = self.directory / _LATEST
        if ptr.is_symlink():
            return None, f"{ptr} is a symbolic link, not this run's pointer"
        if not ptr.is_file():
            return None, f"there is no {ptr}"
        try:
            with ptr.open("rb") as f:
                name = f.read(64).decode("ascii").strip()
        except (OSError, UnicodeDecodeError) as err:
            return None, f"{ptr} is unreadable ({err})"
        if _step_of(name) is None:
            return None, f"{ptr} holds {name[:40]!r}, not a checkpoint name like step_000050"
        return self.directory / name, None

    def latest(self) -> Path | None:
        """Folder of the newest complete checkpoint, or ``None`` when there is none at all.

        ``LATEST`` is used when it names a checkpoint that passes :meth:`verify`; otherwise a
        :class:`CheckpointFallbackWarning` names the problem and the newest checkpoint folder
        that passes is returned instead.

        Raises:
            CheckpointError: checkpoints exist but none of them passes its checks (each one's
                problem is listed), so that a resume never silently restarts from step 0.
        """
        target, problem = self._pointer()
        if target is not None:
            try:
                self.verify(target)
                return target
            except CheckpointError as err:
                problem = f"{self.directory / _LATEST} names {target.name}, which fails: {err}"
        candidates = self._candidates()
        if problem.startswith("there is no") and not candidates:
            return None
        failures = []
        for folder in candidates:
            if folder == target:
                continue
            try:
                self.verify(folder)
            except CheckpointError as err:
                failures.append(f"{folder.name}: {err}")
                continue
            msg = f"{problem}; falling back to {folder} (the newest complete checkpoint)"
            if failures:
                msg += " after skipping " + "; ".join(failures)
            warnings.warn(msg, CheckpointFallbackWarning, stacklevel=2)
            log.warning(msg)
            return folder
        if not candidates:
            raise CheckpointError(f"{problem}, and {self.directory} holds no checkpoint folder; "
                                  "start without resume=true (or restore the checkpoints).")
        raise CheckpointError(
            f"{problem}; no checkpoint in {self.directory} passes its checks ("
            + "; ".join(failures) + "). Restore a copy of the checkpoints or start without "
            "resume=true in a new run_dir."
        )

    def latest_step(self) -> int | None:
        """Step of :meth:`latest` (``None`` when there is no checkpoint)."""
        folder = self.latest()
        return None if folder is None else self.path_step(folder)

    # ------------------------------------------------------------------ save / load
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
        (tmp / MANIFEST).write_text(json.dumps(
            {"format": _MANIFEST_FORMAT, "step": int(step), "files": file_digests(tmp)},
            indent=1, sort_keys=True))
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
        self._verified.pop(final, None)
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
        """Loads every agent's replay from ``folder`` (default: :meth:`latest`); returns the state.

        The folder is verified first (every file against ``MANIFEST.json``). Nets and
        optimizers are in the returned state (``state["loop"]``); the caller restores them with
        ``CSARLoop.load_state_dict``.

        Raises:
            FileNotFoundError: there is no checkpoint, or it lacks a replay for an agent.
            CheckpointError: the checkpoint fails its checks (see :meth:`latest`).
        """
        folder = self.latest() if folder is None else Path(folder)
        if folder is None:
            raise FileNotFoundError(
                f"no checkpoint in {self.directory}; run without resume=true first, or point "
                "run_dir at a run folder that holds checkpoints/LATEST."
            )
        self.verify(folder)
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

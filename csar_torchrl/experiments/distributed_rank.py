"""Who a distributed rank is and how the ranks agree: collectives, run folder, resume step.

The parts of :class:`~csar_torchrl.experiments.distributed_run.DistributedCSARRun` that talk to
the other ranks, kept apart from its training loop:

* :func:`rank_names` and :class:`RankContext`: the robot of each rank and this process's rank,
  world size and torchrun attempt.
* :class:`RankCollectives`: every collective of a rank on its group with timeout
  ``dist.timeout_s``, any failure turned into a :class:`~csar_torchrl.consensus.ConsensusPeerError`
  that names the step; the process-group set-up; the agreements (the run folder rank 0 picks, the
  robot PC's host name, the newest checkpoint step every rank holds); the consensus mixer and
  degraded mode (the survivors of a lost peer regroup and re-weight the remaining graph).

Only JSON goes between ranks (as uint8 tensors): nothing is unpickled from a peer.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import socket
import time
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from omegaconf import DictConfig

from csar_torchrl.consensus import (
    ConsensusPeerError,
    DistributedConsensusMixer,
    all_gather_json,
    broadcast_json,
    init_consensus_process_group,
)
from csar_torchrl.experiments.run_checkpoint import RunCheckpointer
from csar_torchrl.experiments.run_dir import (
    RESUME_OPERATIONAL,
    prepare_run_dir,
    write_json,
    write_run_config,
)
from csar_torchrl.json_files import read_json

__all__ = ["DegradableMixer", "RankCollectives", "RankContext", "rank_names"]

_RUN_MARKER = "dist_run.json"
# keys that may differ on resume: the single-process ones and how the job is wired
_OPERATIONAL = (*RESUME_OPERATIONAL, "dist", "launch", "real_host", "log_every")


def rank_names(world_size: int, real_rank: int | None) -> list[str]:
    """The robot of each rank: ``"real"`` at ``real_rank``, ``"sim0"``, ``"sim1"``, ... elsewhere.

    Examples:
        >>> rank_names(3, 0)
        ['real', 'sim0', 'sim1']
        >>> rank_names(3, None)
        ['sim0', 'sim1', 'sim2']
    """
    if real_rank is not None and not 0 <= int(real_rank) < world_size:
        raise ValueError(
            f"real_rank={real_rank} but the job has {world_size} ranks (0..{world_size - 1}). "
            "Fix: set real_rank to the rank of the process on the robot's PC, or null for "
            "sim-only."
        )
    names, k = [], 0
    for r in range(world_size):
        if real_rank is not None and r == int(real_rank):
            names.append("real")
        else:
            names.append(f"sim{k}")
            k += 1
    return names


class RankContext:
    """Who this process is: rank, world size, local rank and torchrun attempt (from the env).

    ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` are set by torchrun, or by hand for a launch
    without it (one process per machine); ``TORCHELASTIC_RESTART_COUNT`` counts torchrun's
    restarts (0 on the first attempt).
    """

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        try:
            self.rank = int(env["RANK"])
            self.world_size = int(env["WORLD_SIZE"])
        except KeyError as err:
            raise ValueError(
                f"{err.args[0]} is not set. Fix: on one machine start M ranks with "
                "`python recipes/csar_distributed.py launch.nproc=M`; across machines use "
                "torchrun (docs/distributed.md), or set RANK, WORLD_SIZE, MASTER_ADDR and "
                "MASTER_PORT for each process."
            ) from None
        self.local_rank = int(env.get("LOCAL_RANK", self.rank))
        self.attempt = int(env.get("TORCHELASTIC_RESTART_COUNT", "0"))
        self.under_torchrun = "TORCHELASTIC_RUN_ID" in env


class RankCollectives:
    """The collectives, agreements and degraded mode of one rank (a base of the rank's run).

    The run that derives from it sets ``cfg`` (the ``csar_distributed`` config), ``ctx`` (a
    :class:`RankContext`), ``names`` (:func:`rank_names`), ``recipe``, ``log`` (a
    :class:`logging.Logger`), ``step``, ``dropped`` and ``_epoch`` in its constructor, and
    ``device``, ``backend``, ``resume``, ``checkpointer`` (a
    :class:`~csar_torchrl.experiments.run_checkpoint.RunCheckpointer`), ``topology`` and
    ``_net`` (the module mixed) before the methods that use them. :meth:`_init_process_group`
    sets ``group``, ``members`` and the job's store.
    """

    cfg: DictConfig
    ctx: RankContext
    names: list[str]
    recipe: str
    log: logging.Logger
    step: int
    dropped: list[str]
    device: torch.device
    backend: str
    resume: bool
    checkpointer: RunCheckpointer | None
    group: Any
    members: list[int]

    # ------------------------------------------------------------------ collectives
    def _collective(self, what: str, fn, *args, **kwargs):
        t0 = time.monotonic()
        try:
            return fn(*args, group=self.group, **kwargs)
        except ConsensusPeerError:
            raise
        except Exception as e:  # noqa: BLE001 - DistBackendError, DistNetworkError, ...
            raise ConsensusPeerError(
                f"rank {self.ctx.rank}/{self.ctx.world_size}: {what} failed after "
                f"{time.monotonic() - t0:.1f} s (timeout {float(self.cfg.dist.timeout_s):g} s) "
                f"at step {self.step}: a peer process died, hung or is unreachable. Cause: "
                f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            ) from e

    def _gather_json(self, what: str, obj: Any) -> list[Any]:
        # JSON as uint8 tensors: nothing is unpickled from a peer
        return self._collective(what, all_gather_json, obj)

    def _min_int(self, what: str, value: int) -> int:
        t = torch.tensor([int(value)], dtype=torch.int64, device=self.device)
        self._collective(what, dist.all_reduce, t, op=dist.ReduceOp.MIN)
        return int(t.item())

    # ------------------------------------------------------------------ set-up
    def _init_process_group(self) -> None:
        cfg = self.cfg.dist
        # the store the group runs on, kept for a degraded regroup
        self._store = init_consensus_process_group(
            rank=self.ctx.rank, world_size=self.ctx.world_size, backend=self.backend,
            timeout_s=float(cfg.init_timeout_s), interface=cfg.get("interface"),
            master_addr=None if self.ctx.under_torchrun else cfg.get("master_addr"),
            master_port=None if self.ctx.under_torchrun else cfg.get("master_port"),
            allow_exposed_store=bool(cfg.get("allow_exposed_store", False)))
        # the training loop's collectives time out after dist.timeout_s (a step), not init's
        self.group = dist.new_group(timeout=datetime.timedelta(seconds=float(cfg.timeout_s)))
        self.members = list(range(self.ctx.world_size))  # original ranks still in the job

    def _agree_run_dir(self) -> Path:
        """Rank 0 picks (or finds, when resuming) the run folder; every rank gets its name.

        The folder is chosen as in the single-process recipes
        (:func:`~csar_torchrl.experiments.run_dir.prepare_run_dir`: a folder holding another run
        is refused unless resuming) and, on resume, the config is compared with the run's
        ``config.yaml`` (:func:`~csar_torchrl.experiments.run_dir.write_run_config`): a changed
        experiment is refused, naming the keys (``dist.*``, ``real_host`` and ``log_every`` may
        change).
        """
        cfg, resume = self.cfg, self.resume
        choice: dict[str, Any] = {}
        if self.ctx.rank == 0:
            try:
                run_dir = prepare_run_dir(cfg.get("run_dir"), recipe=self.recipe, resume=resume,
                                          root=cfg.runs_root, marker=_RUN_MARKER,
                                          subdirs=("plots",))
                if resume:
                    self._check_run_marker(run_dir)
                write_run_config(run_dir, cfg, resume=resume, operational=_OPERATIONAL)
                choice["run_dir"] = str(run_dir)
            except (FileNotFoundError, ValueError) as e:
                choice["error"] = f"{type(e).__name__}: {e}"
        choice = self._collective("agreeing on the run folder", broadcast_json, choice, src=0)
        if "error" in choice:
            raise ValueError(f"rank 0 could not set up the run folder: {choice['error']}")
        run_dir = Path(choice["run_dir"])
        if self.ctx.rank == 0:
            write_json(run_dir / _RUN_MARKER, {
                "world_size": self.ctx.world_size, "robots": self.names,
                "real_rank": cfg.get("real_rank"), "backend": self.backend,
                "attempt": self.ctx.attempt})
        return run_dir

    def _check_run_marker(self, path: Path) -> None:
        marker = path / _RUN_MARKER
        old = read_json(marker, max_bytes=1 << 20, what="distributed run marker")
        if not (isinstance(old, dict) and type(old.get("world_size")) is int
                and isinstance(old.get("robots"), list)):
            raise ValueError(f"{marker} is not a distributed run marker (world_size, robots); "
                             "the run folder is corrupted: start a new run_dir.")
        if old["world_size"] != self.ctx.world_size or old["robots"] != self.names:
            raise ValueError(
                f"{path} was run with {old['world_size']} ranks {old['robots']}, this job "
                f"has {self.ctx.world_size} ranks {self.names}. Fix: resume with the same "
                "number of processes and real_rank, or start a new run_dir.")

    def _check_real_host(self) -> None:
        """With ``real_host`` set, the rank ``real_rank`` must run on that machine."""
        hosts = self._gather_json("gathering host names", socket.gethostname())
        self.log.info("hosts per rank: %s", hosts)
        want, real = self.cfg.get("real_host"), self.cfg.get("real_rank")
        if want is not None and real is not None and hosts[int(real)] != str(want):
            raise ValueError(
                f"real_rank={real} runs on {hosts[int(real)]!r}, not on real_host={want!r} "
                f"(hosts per rank: {hosts}). Fix: launch with static rendezvous "
                "(--node-rank, the robot PC as node 0) or set real_rank to the robot PC's rank.")

    def _agree_resume_step(self) -> int:
        """The newest checkpoint step every rank holds (0: start from scratch)."""
        mine = (self.checkpointer.latest_step() or 0) if self.resume else 0
        start = self._min_int("agreeing on the resume step", mine)
        if self.resume:
            steps = self._gather_json("gathering checkpoint steps", mine)
            self.log.info("resume: latest checkpoint step per rank %s -> every rank resumes "
                          "from step %d", steps, start)
        return start

    def _make_mixer(self) -> DistributedConsensusMixer:
        cfg = self.cfg.consensus
        mixer = DistributedConsensusMixer(
            self._net, self.topology, include_buffers=bool(cfg.include_buffers),
            steps=int(cfg.get("steps", 1)), group=self.group,
            agent_names=[self.names[r] for r in self.members])  # group rank i = members[i]
        mixer.timeout_s = float(self.cfg.dist.timeout_s)  # the group's timeout, for its errors
        return mixer

    def _regroup(self, err: ConsensusPeerError) -> None:
        """Degraded mode: the survivors form a new group and re-weight the remaining graph.

        Every survivor announces itself in the job's store, waits ``dist.degraded_grace_s``;
        the lowest surviving rank then fixes the member list, and all members start a new
        default group (ranks renumbered in order) on a fresh store prefix. The topology is
        :meth:`Topology.remove_agents` of the dead ranks (Metropolis weights rebuilt).

        Raises:
            ConsensusPeerError: ``err`` when degraded mode is off, or when regrouping is
                impossible (the store's host -- rank 0, or torchrun's agent -- is gone).
        """
        cfg = self.cfg.dist
        if not bool(cfg.get("degraded", False)):
            raise err
        me, epoch = self.ctx.rank, self._epoch
        prefix = f"csar_torchrl/degraded_{epoch}"
        timeout = datetime.timedelta(seconds=float(cfg.timeout_s))
        self.log.warning("degraded mode: %s -- regrouping the survivors", str(err).splitlines()[0])
        try:
            self._store.set(f"{prefix}/alive/{me}", "1")
            time.sleep(float(cfg.get("degraded_grace_s", 5.0)))
            alive = [r for r in self.members if self._store.check([f"{prefix}/alive/{r}"])]
            if me == min(alive):
                self._store.set(f"{prefix}/members", json.dumps(alive))
            self._store.wait([f"{prefix}/members"], timeout)
            members = json.loads(self._store.get(f"{prefix}/members"))
        except Exception as e:  # noqa: BLE001 - the store died with its host
            raise ConsensusPeerError(
                f"{err}\nDegraded mode could not regroup: the job's store is unreachable "
                f"({type(e).__name__}: {e}); its host (rank 0 without torchrun, or torchrun's "
                "agent) is gone. Restart the job instead.") from err
        if me not in members:
            raise ConsensusPeerError(
                f"{err}\nDegraded mode: this rank reached the regroup after the grace period "
                f"(members {members}); raise dist.degraded_grace_s.") from err
        dead = [r for r in self.members if r not in members]
        try:
            dist.destroy_process_group()
        except Exception:  # noqa: BLE001 - the broken group may not tear down cleanly
            pass
        dist.init_process_group(self.backend, store=dist.PrefixStore(f"{prefix}/pg", self._store),
                                rank=members.index(me), world_size=len(members), timeout=timeout)
        self.group = dist.group.WORLD
        self.topology = self.topology.remove_agents([self.members.index(r) for r in dead])
        self.members, self._epoch = members, epoch + 1
        self.dropped += [self.names[r] for r in dead]
        self.log.warning(
            "degraded mode at step %d: dropped rank(s) %s (%s); %d survivors %s continue, "
            "Metropolis weights rebuilt on the remaining graph (%r)", self.step, dead,
            ", ".join(self.names[r] for r in dead), len(members),
            [self.names[r] for r in members], self.topology)


class DegradableMixer:
    """The run's mixer; in degraded mode a mix that loses a peer regroups and mixes again.

    Args:
        run: the rank's run (its ``_regroup`` and ``_make_mixer`` are called on a lost peer).
        mixer: the :class:`~csar_torchrl.consensus.DistributedConsensusMixer` of the run.
    """

    def __init__(self, run: RankCollectives, mixer: DistributedConsensusMixer) -> None:
        self.run, self.mixer = run, mixer

    def mix(self) -> None:
        degraded = bool(self.run.cfg.dist.get("degraded", False))
        # a mix that fails half-way has overwritten its first chunks: keep a copy to redo it
        net = self.mixer.module
        saved = ({k: v.detach().clone() for k, v in net.state_dict().items()}
                 if degraded else None)
        try:
            self.mixer.mix()
        except ConsensusPeerError as err:
            self.run._regroup(err)  # raises unless degraded mode regrouped the survivors
            net.load_state_dict(saved)  # in place: every alias keeps its storage
            num_mixes = self.mixer.num_mixes
            self.mixer = self.run._make_mixer()
            self.mixer.num_mixes = num_mixes
            self.mixer.mix()

    @property
    def num_mixes(self) -> int:
        return self.mixer.num_mixes

    def disagreement(self) -> float:
        return self.mixer.disagreement()

    def state_dict(self) -> dict:
        return self.mixer.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.mixer.load_state_dict(state)

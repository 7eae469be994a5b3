"""Distributed CSAR: one agent and one robot per process, consensus over ``torch.distributed``.

Every rank runs the CSAR iteration of :class:`~csar_torchrl.training.CSARLoop` for its own
robot (the rank ``real_rank`` drives ``env.real``, every other rank a ``env.sim``), and the
mixing step is a :class:`~csar_torchrl.consensus.DistributedConsensusMixer` over all ranks, in
the same CTA / ATC order as the single-process loop::

    CTA (the paper):  psi_r <- sum_k W_rk psi_k - alpha Gamma_r   (mix between backward and step)
    ATC (diffusion):  psi_r <- sum_k W_rk (psi_k - alpha Gamma_k) (mix after the step)

Run folder (rank 0 picks it and tells the others; across machines each node writes the folders
of its own ranks under the same name)::

    <run_dir>/dist_run.json           world size, robot of each rank (rank 0)
    <run_dir>/config.yaml             the resolved config (rank 0)
    <run_dir>/metrics.json            summary of all robots, gathered by rank 0 at the end
    <run_dir>/plots/success.png       windowed success, loss, epsilon of every robot (rank 0)
    <run_dir>/rank<r>/logs/           rank r's TorchRL logger (CSV: logs/csv/scalars/<robot>/...)
    <run_dir>/rank<r>/train.log       rank r's events (start, resume step, checkpoints, faults)
    <run_dir>/rank<r>/checkpoints/    rank r's atomic checkpoints (RunCheckpointer, one agent)
    <run_dir>/rank<r>/metrics.json    rank r's own summary; final.pt its final agent

Faults. Every collective of the training loop runs on a group with timeout ``dist.timeout_s``
(default 300 s, above the slowest real-robot step). When a peer dies or hangs, the survivors
get :class:`~csar_torchrl.consensus.ConsensusPeerError` within that timeout; :func:`main`
logs it with the rank's latest checkpoint and exits with :data:`EXIT_PEER_FAILURE`. Checkpoints
are written atomically, so they stay loadable whatever moment a process dies. A restart
(``torchrun --max-restarts=k``, or ``resume=true``) resumes every rank from the same step: the
newest checkpoint step that every rank holds (an ``all_reduce(MIN)`` of the ranks' latest steps;
ranks checkpoint at the same steps, so they are at most one period apart and ``keep >= 2``
guarantees that step is still on disk).

The collectives, the agreements between ranks (run folder, real host, resume step) and degraded
mode are in :mod:`csar_torchrl.experiments.distributed_rank`; this module is the rank's run.
"""

from __future__ import annotations

import copy
import logging
import math
import os
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.consensus import ConsensusPeerError
from csar_torchrl.experiments.distributed_rank import (
    DegradableMixer,
    RankCollectives,
    RankContext,
    rank_names,
)
from csar_torchrl.experiments.experiment import (
    _plain,
    build_agents,
    ensure_pretrained,
    make_env,
    seed_everything,
)
from csar_torchrl.experiments.plotting import plot_run
from csar_torchrl.experiments.run_checkpoint import RunCheckpointer
from csar_torchrl.experiments.run_dir import write_json
from csar_torchrl.experiments.run_logger import RunLogger
from csar_torchrl.modules import resolve_precision
from csar_torchrl.training.checkpoint import save_checkpoint
from csar_torchrl.training.csar import CSARLoop, derive_seed
from csar_torchrl.training.metrics import SuccessTracker, windowed_success
from csar_torchrl.training.runner import (
    Disagreement,
    Runner,
    StepLogLine,
    instantiate_callbacks,
    param_checksum,
)
from csar_torchrl.training.strategies import load_pretrained, make_topology

__all__ = [
    "EXIT_PEER_FAILURE",
    "DistributedCSARRun",
    "main",
]

EXIT_PEER_FAILURE = 3  # exit status of a rank whose peer died / hung (see main)


def _device(cfg: DictConfig, ctx: RankContext) -> torch.device:
    dev = str(cfg.get("device", "auto"))
    if dev == "auto":
        dev = f"cuda:{ctx.local_rank % torch.cuda.device_count()}" \
            if torch.cuda.is_available() else "cpu"
    device = torch.device(dev)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return device


def _backend(cfg: DictConfig, device: torch.device) -> str:
    backend = str(cfg.dist.get("backend", "auto"))
    if backend == "auto":
        return "nccl" if device.type == "cuda" else "gloo"
    if backend == "nccl" and device.type != "cuda":
        raise ValueError("dist.backend=nccl needs CUDA tensors. Fix: device=auto/cuda on a GPU "
                         "machine, or dist.backend=gloo on CPU.")
    return backend


class _HostActions:
    """An agent on a GPU whose ``act`` hands its actions back on the env's device (the CPU)."""

    def __init__(self, agent: Any, device: str = "cpu") -> None:
        self._agent, self._env_device = agent, device

    def act(self, td, explore: bool = True):
        return self._agent.act(td, explore=explore).to(self._env_device)

    def __getattr__(self, name: str):
        return getattr(self._agent, name)


def _pretrain_cfg(cfg: DictConfig) -> DictConfig:
    # experiment.train (which ensure_pretrained runs) reads these single-process keys.
    out = copy.deepcopy(cfg)
    OmegaConf.set_struct(out, False)  # ensure_pretrained merges in keys of its own
    out.num_sim, out.parallel_envs, out.progress = 1, False, False
    # the single-process pre-training runs on the CPU and knows no device "auto" (a
    # distributed-only value: cuda:LOCAL_RANK or cpu)
    out.device = "cpu"
    out.callbacks = []  # the rank's ops (e.g. a test's fault) belong to its run, not to this
    return out


class DistributedCSARRun(RankCollectives):
    """One rank of a distributed CSAR run; :meth:`run` trains it and returns its summary.

    Args:
        cfg: the ``csar_distributed`` recipe config (sections ``env``, ``net``, ``agent``,
            ``consensus``, ``pretrain``, ``metrics``, ``checkpoint``, ``logger``, ``dist``,
            ``fault``; keys ``seed``, ``total_steps``, ``real_rank``, ``device``, ...).

    Keyword Args:
        recipe: sub-folder of ``runs_root`` for run folders.
        environ: the process environment (default ``os.environ``).

    Examples:
        >>> # on every rank (torchrun sets RANK, WORLD_SIZE, ...):
        >>> # summary = DistributedCSARRun(cfg).run()
    """

    def __init__(self, cfg: DictConfig, *, recipe: str = "csar_distributed",
                 environ: dict[str, str] | None = None) -> None:
        self.cfg = cfg
        self.recipe = recipe
        self.ctx = RankContext(environ)
        self.names = rank_names(self.ctx.world_size, cfg.get("real_rank"))
        self.name = self.names[self.ctx.rank]
        self.group = None
        self.run_dir: Path | None = None
        self.rank_dir: Path | None = None
        self.checkpointer: RunCheckpointer | None = None
        self.step = 0
        self.dropped: list[str] = []  # robots lost in degraded mode
        self._epoch = 0  # degraded regroups so far
        self.log = logging.getLogger(f"csar_torchrl.distributed.rank{self.ctx.rank}")
        self.log.setLevel(logging.INFO)
        self.log.propagate = False
        if not self.log.handlers:
            h = logging.StreamHandler(sys.stderr)
            h.setFormatter(logging.Formatter(
                f"%(asctime)s [rank {self.ctx.rank} {self.name}] %(levelname)s %(message)s"))
            self.log.addHandler(h)
        if int(cfg.checkpoint.keep) < 2:
            raise ValueError(
                f"checkpoint.keep={cfg.checkpoint.keep}: distributed runs need >= 2 (a rank "
                "killed while saving may be one checkpoint behind the others, and every rank "
                "resumes from the newest step all ranks hold). Fix: checkpoint.keep=2."
            )

    def _set_step(self, *, step: int, out: Any, runner: Any) -> None:
        self.step = step  # for the errors of the collectives (pre_step op of the runner)

    def run(self) -> dict[str, Any]:
        """Trains this rank's agent for ``total_steps`` CSAR iterations; returns its summary."""
        cfg, ctx = self.cfg, self.ctx
        t0 = time.time()
        torch.set_num_threads(int(cfg.get("num_threads", 1)))
        self.device = _device(cfg, ctx)
        self.backend = _backend(cfg, self.device)
        self.resume = bool(cfg.get("resume", False)) or ctx.attempt > 0
        total = int(cfg.total_steps)

        # pre-training before the process group: it may take longer than any timeout. On one
        # machine the first rank pre-trains and the others wait on the cache's file lock.
        init_state, pre_info = None, None
        if cfg.pretrain.get("level") is not None:
            init_state, pre_info = ensure_pretrained(_pretrain_cfg(cfg), float(cfg.pretrain.level))

        self._init_process_group()
        self.run_dir = self._agree_run_dir()
        self.rank_dir = self.run_dir / f"rank{ctx.rank}"
        self.rank_dir.mkdir(parents=True, exist_ok=True)
        fh = logging.FileHandler(self.rank_dir / "train.log")
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self.log.addHandler(fh)
        # precision "auto" resolved once per rank and reported in its start line
        real_overrides = _plain(cfg.get("real_agent") or {}) if self.name == "real" else {}
        asked = {**_plain(cfg.agent), **real_overrides}.get("precision", "auto")
        precision = resolve_precision(str(asked), self.device, log=False)
        self.log.info("start: attempt %d, rank %d/%d drives %s, backend %s, device %s, "
                      "precision %s%s, run %s", ctx.attempt, ctx.rank, ctx.world_size,
                      self.name, self.backend, self.device, precision,
                      " (auto)" if asked == "auto" else "", self.run_dir)
        self.checkpointer = RunCheckpointer(self.rank_dir / "checkpoints",
                                            keep=int(cfg.checkpoint.keep))
        self._check_real_host()
        start = self._agree_resume_step()
        self.step = start

        # this rank's robot and agent; seeds derived from (seed, rank)
        seed = derive_seed(int(cfg.seed), ctx.rank)
        seed_everything(seed)
        env_cfg = cfg.env.real if self.name == "real" else cfg.env.sim
        factory = partial(make_env, env_cfg)
        env = factory(derive_seed(seed, 0, start))
        agent = build_agents(cfg, env.action_spec, 1, agent_overrides={
            **real_overrides, "device": str(self.device), "precision": precision})[0]
        if init_state is not None:
            load_pretrained(agent, init_state)
        topology = make_topology(cfg.consensus.topology, ctx.world_size,
                                 real_index=cfg.get("real_rank") or 0,
                                 weights=cfg.consensus.weights,
                                 center_self_weight=cfg.consensus.get("center_self_weight"))
        self.topology = topology
        self._net = agent.net
        mixer = DegradableMixer(self, self._make_mixer())
        if init_state is not None:
            sums = self._gather_json("comparing pre-trained models", param_checksum(agent.net))
            if len(set(sums)) != 1:
                raise ValueError(
                    f"the ranks loaded different pre-trained models (checksums {sums}). Fix: "
                    f"copy rank 0's pre-training cache ({pre_info['cache']}) to every machine.")
        actor = agent if self.device.type == "cpu" else _HostActions(agent)
        loop = CSARLoop([actor], envs=[env], names=[self.name], mixer=mixer,
                        order=cfg.consensus.order, mix_every=int(cfg.consensus.every),
                        env_factories=[factory])
        window, threshold = int(cfg.metrics.window), float(cfg.metrics.threshold)
        tracker = SuccessTracker([self.name], window=window, threshold=threshold)
        runner = Runner(loop, agents=[agent], tracker=tracker, logger=None,
                        checkpointer=self.checkpointer, total_steps=total,
                        every=int(cfg.checkpoint.every),
                        env_resync=str(cfg.checkpoint.get("env_resync", "rebuild")), seed=seed,
                        on_checkpoint=lambda k: self.log.info("checkpoint step %d", k))
        rng = None
        if start > 0:
            folder = self.checkpointer.path(start)
            if not (folder / "state.pt").is_file():
                raise FileNotFoundError(
                    f"rank {ctx.rank} has no checkpoint {folder} (the step every rank holds). "
                    "Fix: keep checkpoint.keep >= 2, or start a new run_dir.")
            rng = runner.restore(self.checkpointer.load([agent], folder))
        runner.logger = RunLogger(self.rank_dir, backend=cfg.logger.backend,
                                  exp_name=cfg.logger.exp_name,
                                  resume_step=start if self.resume else None)

        runner.register_op("pre_step", self._set_step)
        runner.register_op("step_log", Disagreement(
            mixer, every=int(cfg.metrics.get("disagreement_every", 10))))
        runner.register_op("post_step", StepLogLine(
            self.log, self.name, every=int(cfg.get("log_every", 10)), total=total))
        for dest, op in instantiate_callbacks(cfg.get("callbacks"), log=self.log, rank=ctx.rank,
                                              attempt=ctx.attempt, names=[self.name]):
            runner.register_op(dest, op)
        runner.run(start, rng_state=rng)
        loop.close()

        save_checkpoint(self.rank_dir / "final.pt", {
            "agent": agent.state_dict(), "name": self.name, "rank": ctx.rank})
        mine = {
            "rank": ctx.rank, "robot": self.name, "steps": tracker.steps(self.name),
            "history": [int(v) for v in tracker.history[self.name]],
            "final_success": tracker.rate(self.name),
            "steps_to_threshold": tracker.steps_to_threshold(self.name),
            "param_checksum": param_checksum(agent.net), "num_mixes": loop.num_mixes,
            "resumed_from": start, "attempt": ctx.attempt, "wall_time_s": time.time() - t0,
            # per step, for the run's plot (null: no update that step)
            **{k: [v if math.isfinite(v) else None for v in runner.curves.get(
                self.name, {}).get(k, [])] for k in ("loss", "epsilon")},
        }
        write_json(self.rank_dir / "metrics.json", mine)
        everyone = self._gather_json("gathering the summaries", mine)
        summary = {
            "strategy": "sim_and_real_distributed", "world_size": ctx.world_size,
            "robots": [self.names[r] for r in self.members], "real_rank": cfg.get("real_rank"),
            "dropped": list(self.dropped),
            "main": "real" if "real" in self.names else self.names[0],
            "num_sim": sum(self.names[r] != "real" for r in self.members),
            "seed": int(cfg.seed),
            "steps": total, "window": window, "threshold": threshold,
            "topology": cfg.consensus.topology, "order": cfg.consensus.order,
            "backend": self.backend, "resumed_from": start, "attempt": ctx.attempt,
            "history": {e["robot"]: e["history"] for e in everyone},
            "final_success": {e["robot"]: e["final_success"] for e in everyone},
            "steps_to_threshold": {e["robot"]: e["steps_to_threshold"] for e in everyone},
            "param_checksum": [e["param_checksum"] for e in everyone],
            "num_mixes": loop.num_mixes, "run_dir": str(self.run_dir),
            "wall_time_s": time.time() - t0,
        }
        if pre_info is not None:
            summary["pretrained"] = pre_info
        if dist.get_rank(self.group) == 0:
            curves = {n: windowed_success(h, window).tolist()
                      for n, h in summary["history"].items()}
            summary["plot"] = str(plot_run(
                curves, self.run_dir / "plots" / "success.png", threshold=threshold,
                title=f"distributed CSAR, {ctx.world_size} ranks, seed {cfg.seed}",
                highlight=summary["main"], window=window,
                loss={e["robot"]: e["loss"] for e in everyone},
                epsilon={e["robot"]: e["epsilon"] for e in everyone}))
            write_json(self.run_dir / "metrics.json", summary)
        self.log.info("done: %d steps (resumed from %d), final success rate %.2f", total, start,
                      tracker.rate(self.name))
        self._collective("final barrier", dist.barrier)
        dist.destroy_process_group()
        return summary

def _flush_logs(log: logging.Logger) -> None:
    for h in log.handlers:
        h.flush()
    sys.stdout.flush()
    sys.stderr.flush()


def main(cfg: DictConfig, *, recipe: str = "csar_distributed") -> dict[str, Any]:
    """Runs this rank; on a dead / hung peer logs a clear error and exits with status 3.

    The exit skips Python's teardown (``os._exit``): a broken process group can block in its
    destructor, and the run must never hang. The rank's checkpoints are complete on disk.
    """
    run = DistributedCSARRun(cfg, recipe=recipe)
    try:
        return run.run()
    except ConsensusPeerError as e:
        latest = run.checkpointer.latest() if run.checkpointer is not None else None
        run.log.error(
            "%s\nStopping rank %d (%s) at step %d. Latest checkpoint of this rank: %s. Restart "
            "the job with the same command (torchrun --max-restarts=k does it automatically, "
            "or add resume=true): every rank resumes from the newest step all ranks hold.",
            e, run.ctx.rank, run.name, run.step, latest if latest is not None else "none yet")
        _flush_logs(run.log)
        os._exit(EXIT_PEER_FAILURE)

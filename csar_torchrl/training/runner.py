"""The one outer training loop: a CSAR iteration per step, then logging, callbacks, checkpoints.

:class:`Runner` is used by every strategy of :func:`~csar_torchrl.experiments.single_run.train`
(sim-only pre-training included) and by each rank of
:class:`~csar_torchrl.experiments.distributed_run.DistributedCSARRun`. One step::

    pre_step ops                              (e.g. a test's fault injection)
    out = loop.step()                         one CSAR iteration (Algorithm 1), mixing included
    tracker.update(...)                       windowed success per robot
    scalars = per-robot scalars + step_log ops (group rates, disagreement, frozen eval)
    logger.log(scalars, step)
    post_step ops                             (progress bar, level files, a log line); an op
                                              returning True stops the run here
    at step % every == 0 (< total):           env resync, then an atomic checkpoint

Ops are registered with :meth:`Runner.register_op` under one of :data:`DESTINATIONS` (the
names follow TorchRL's ``Trainer.register_op``); each is called as ``op(step=, out=, runner=)``
(``out`` is ``None`` for ``pre_step``). Recipes add their own ops from a config list
``callbacks``, built by the application
(:func:`csar_torchrl.experiments.callbacks.instantiate_callbacks`).

Determinism: at step 0 and at every boundary the envs are reset with seeds derived from
``(seed, robot, step)`` before the RNG states are captured, so a run resumed from a checkpoint
replays the same steps as an uninterrupted one (see :mod:`csar_torchrl.experiments.build`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch

from csar_torchrl.training.checkpoint import capture_rng_state, restore_rng_state
from csar_torchrl.training.strategies import is_real

__all__ = [
    "Checkpointer",
    "DESTINATIONS",
    "ENV_RESYNC_MODES",
    "Disagreement",
    "GroupRates",
    "ProgressBar",
    "RunResult",
    "Runner",
    "StepLogLine",
    "param_checksum",
]

#: ``checkpoint.env_resync``: how the envs are brought back to a replayable state at step 0
#: and at every checkpoint boundary, so that a resumed run sees the envs an uninterrupted run
#: sees. ``"rebuild"``: each env is built anew (its ``env_factories`` entry) with a seed derived
#: from ``(seed, robot, step)`` and reset (exact resume); ``"reseed"``: only ``set_seed`` with
#: that seed and a reset (exact where ``set_seed`` re-seeds every random source); ``"never"``:
#: no resync at checkpoints (a physical robot; a resumed run goes on from a new scene, so it
#: is approximate)
ENV_RESYNC_MODES = ("rebuild", "reseed", "never")
DESTINATIONS = ("pre_step", "step_log", "post_step")

Op = Callable[..., Any]


class Checkpointer(Protocol):
    """What :class:`Runner` needs of its checkpointer: one atomic save per checkpoint step.

    :class:`~csar_torchrl.experiments.run_checkpoint.RunCheckpointer` (run folders, manifests,
    ``LATEST``, fallback) implements it.
    """

    def save(self, step: int, state: dict[str, Any], agents: list[Any]) -> Any:
        """Writes ``state`` and every agent's replay as checkpoint ``step``."""


def param_checksum(net: torch.nn.Module) -> float:
    """Sum of every parameter in float64: a cheap fingerprint of a network's weights.

    Examples:
        >>> net = torch.nn.Linear(2, 1)
        >>> with torch.no_grad():
        ...     _ = net.weight.fill_(1.0), net.bias.fill_(0.5)
        >>> param_checksum(net)
        2.5
    """
    with torch.no_grad():
        return float(sum(p.double().sum() for p in net.parameters()))


@dataclass
class RunResult:
    """What :meth:`Runner.run` ends with: the last step done and whether an op stopped it."""

    last_step: int
    stopped_early: bool


class Runner:
    """Runs a :class:`~csar_torchrl.training.CSARLoop` from ``start`` to ``total_steps``.

    Args:
        loop: the CSAR iteration (``step()`` -> ``{robot: {success, reward, loss, epsilon}}``,
            ``reset(seed, key=, rebuild=)``, ``state_dict()`` / ``load_state_dict()``).

    Keyword Args:
        agents: the agents whose replay and weights the checkpointer saves.
        tracker: a :class:`~csar_torchrl.training.metrics.SuccessTracker` over the robots.
        logger: anything with ``log(scalars, step)`` (a
            :class:`~csar_torchrl.experiments.run_logger.RunLogger`).
        checkpointer: a :class:`Checkpointer` (``save(step, state, agents)``).
        total_steps: the last step.
        every: checkpoint (and env resync) period in steps.
        env_resync: one of :data:`ENV_RESYNC_MODES` (``"rebuild"``, ``"reseed"``, ``"never"``).
        seed: the run's seed (the env reset seeds derive from it).
        extra_state: returns entries added to every checkpoint (e.g. levels reached).
        on_checkpoint: called with the step after each checkpoint is written.

    Attributes:
        curves: robot -> ``{"loss": [...], "epsilon": [...]}``, one value per step from step 1
            (NaN: no update; kept in checkpoints, so a resumed run has the whole curves), for
            the run's plot.

    Examples:
        >>> r = Runner.__new__(Runner)
        >>> r.ops = {d: [] for d in DESTINATIONS}
        >>> r.register_op("post_step", lambda step, out, runner: None)
        >>> len(r.ops["post_step"])
        1
    """

    def __init__(
        self,
        loop: Any,
        *,
        agents: Sequence[Any],
        tracker: Any,
        logger: Any,
        checkpointer: Checkpointer,
        total_steps: int,
        every: int,
        env_resync: str,
        seed: int,
        extra_state: Callable[[], Mapping[str, Any]] | None = None,
        on_checkpoint: Callable[[int], None] | None = None,
    ) -> None:
        if env_resync not in ENV_RESYNC_MODES:
            raise ValueError(f"checkpoint.env_resync must be one of {ENV_RESYNC_MODES}, got "
                             f"{env_resync!r}.")
        if int(every) < 1:
            raise ValueError(f"checkpoint.every must be >= 1, got {every}.")
        self.loop, self.agents, self.tracker = loop, list(agents), tracker
        self.logger, self.checkpointer = logger, checkpointer
        self.total_steps, self.every = int(total_steps), int(every)
        self.env_resync, self.seed = env_resync, int(seed)
        self.extra_state, self.on_checkpoint = extra_state, on_checkpoint
        self.ops: dict[str, list[Op]] = {d: [] for d in DESTINATIONS}
        self.step = 0
        self.curves: dict[str, dict[str, list[float]]] = {}
        #: wall seconds of each CSAR iteration (``loop.step()``), one per step from step 1
        #: (NaN: a step run before a resume whose checkpoint did not keep them)
        self.iteration_time_s: list[float] = []

    def register_op(self, dest: str, op: Op) -> None:
        """Adds ``op`` (called as ``op(step=, out=, runner=)``) at ``dest``."""
        if dest not in DESTINATIONS:
            raise ValueError(f"unknown destination {dest!r}: use one of {DESTINATIONS}.")
        self.ops[dest].append(op)

    def restore(self, state: Mapping[str, Any]) -> Any:
        """Loads a checkpoint's loop state (its mixing schedule included) and tracker state;
        returns its RNG state."""
        self.loop.load_state_dict(state["loop"])
        self.tracker.load_state_dict(state["tracker"])
        # a checkpoint without curves: they start NaN-padded
        self.curves = {n: {k: list(v) for k, v in c.items()}
                       for n, c in state.get("curves", {}).items()}
        self.iteration_time_s = [float(v) for v in state.get("iteration_time_s", [])]
        return state["rng"]

    def _record(self, step: int, out: Mapping[str, Any]) -> None:
        for name, o in out.items():
            for key in ("loss", "epsilon"):
                seq = self.curves.setdefault(name, {}).setdefault(key, [])
                del seq[step - 1:]
                seq.extend([float("nan")] * (step - 1 - len(seq)))
                seq.append(float(o[key]))

    def _checkpoint(self, step: int) -> None:
        if self.env_resync != "never":  # replayable env state at the boundary (module doc)
            self.loop.reset(self.seed, key=step, rebuild=self.env_resync == "rebuild")
        self.checkpointer.save(step, {
            "loop": self.loop.state_dict(), "tracker": self.tracker.state_dict(),
            "curves": self.curves, "iteration_time_s": self.iteration_time_s,
            **dict(self.extra_state() if self.extra_state is not None else {}),
            "rng": capture_rng_state()}, self.agents)
        if self.on_checkpoint is not None:
            self.on_checkpoint(step)

    def run(self, start: int = 0, *, rng_state: Any | None = None) -> RunResult:
        """Steps ``start + 1`` .. ``total_steps``; the envs are reset first with ``start``'s seeds.

        Args:
            start: the step of the checkpoint resumed from (0: a fresh run).

        Keyword Args:
            rng_state: that checkpoint's RNG state (restored after the env reset).
        """
        self.loop.reset(self.seed, key=start)  # the envs were just built with these seeds
        if rng_state is not None:
            restore_rng_state(rng_state)
        step, stopped = start, False
        for step in range(start + 1, self.total_steps + 1):
            self.step = step
            for op in self.ops["pre_step"]:
                op(step=step, out=None, runner=self)
            t0 = time.perf_counter()
            out = self.loop.step()  # one CSAR iteration (Algorithm 1)
            times = self.iteration_time_s
            del times[step - 1:]
            times.extend([float("nan")] * (step - 1 - len(times)))
            times.append(time.perf_counter() - t0)
            self._record(step, out)
            scalars: dict[str, float] = {}
            for name, o in out.items():
                self.tracker.update(name, o["success"] > 0.5)
                scalars.update({f"{name}/{k}": o[k]
                                for k in ("success", "reward", "loss", "epsilon")})
                scalars[f"{name}/success_rate"] = self.tracker.rate(name)
            for op in self.ops["step_log"]:
                scalars.update(op(step=step, out=out, runner=self) or {})
            self.logger.log(scalars, step)
            stop = [bool(op(step=step, out=out, runner=self)) for op in self.ops["post_step"]]
            if any(stop):
                stopped = step < self.total_steps
                break
            if step % self.every == 0 and step < self.total_steps:
                self._checkpoint(step)
        for ops in self.ops.values():
            for op in ops:
                if hasattr(op, "close"):
                    op.close()
        return RunResult(last_step=step, stopped_early=stopped)


class GroupRates:
    """``step_log`` op: mean windowed success of the sim robots and of all robots.

    Examples:
        >>> from csar_torchrl.training.metrics import SuccessTracker
        >>> t = SuccessTracker(["sim0", "real"], window=2)
        >>> t.update("sim0", True); t.update("real", False)
        >>> r = type("R", (), {"tracker": t})()
        >>> GroupRates(["sim0", "real"])(step=1, out={}, runner=r)
        {'sim/success_rate': 1.0, 'all/success_rate': 0.5}
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self.sims = [n for n in self.names if not is_real(n)]

    def __call__(self, *, step: int, out: Any, runner: Any) -> dict[str, float]:
        scalars = {}
        if self.sims:
            scalars["sim/success_rate"] = runner.tracker.mean_rate(self.sims)
        scalars["all/success_rate"] = runner.tracker.mean_rate(self.names)
        return scalars


class Disagreement:
    """``step_log`` op: ``consensus/disagreement`` of ``mixer`` every ``every`` steps (0: never).

    Examples:
        >>> d = Disagreement(type("M", (), {"disagreement": lambda self: 0.5})(), every=10)
        >>> d(step=10, out={}, runner=None), d(step=11, out={}, runner=None)
        ({'consensus/disagreement': 0.5}, {})
    """

    def __init__(self, mixer: Any, *, every: int = 10) -> None:
        self.mixer, self.every = mixer, int(every)

    def __call__(self, *, step: int, out: Any, runner: Any) -> dict[str, float]:
        if self.every > 0 and step % self.every == 0:
            return {"consensus/disagreement": self.mixer.disagreement()}
        return {}


class ProgressBar:
    """``post_step`` op: a tqdm bar with the real / sim windowed success and epsilon."""

    def __init__(self, *, total: int, initial: int, desc: str, names: Sequence[str]) -> None:
        from tqdm.auto import tqdm

        self.sims = [n for n in names if not is_real(n)]
        self.bar = tqdm(total=total, initial=initial, desc=desc, dynamic_ncols=True)

    def __call__(self, *, step: int, out: Mapping[str, Any], runner: Any) -> bool:
        tracker = runner.tracker
        post = {"real": f"{tracker.rate('real'):.2f}"} if "real" in out else {}
        if self.sims:
            post["sim"] = f"{tracker.mean_rate(self.sims):.2f}"
        post["eps"] = f"{next(iter(out.values()))['epsilon']:.2f}"
        self.bar.set_postfix(post, refresh=False)
        self.bar.update(1)
        return False

    def close(self) -> None:
        self.bar.close()


class StepLogLine:
    """``post_step`` op: a progress line for robot ``name`` every ``every`` steps and at the end.

    Examples:
        >>> import logging
        >>> op = StepLogLine(logging.getLogger("demo"), "sim0", every=10, total=12)
        >>> op(step=3, out={}, runner=None)
        False
    """

    def __init__(self, log: logging.Logger, name: str, *, every: int, total: int) -> None:
        self.log, self.name, self.every, self.total = log, name, int(every), int(total)

    def __call__(self, *, step: int, out: Mapping[str, Any], runner: Any) -> bool:
        if self.every > 0 and (step % self.every == 0 or step == self.total):
            o = out[self.name]
            self.log.info("step %d/%d: success rate %.2f, loss %.4g, eps %.2f", step,
                          self.total, runner.tracker.rate(self.name), o["loss"], o["epsilon"])
        return False

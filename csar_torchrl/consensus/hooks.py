"""When to mix: combine-then-adapt (CTA, the paper) or adapt-then-combine (ATC).

With psi_t the stacked parameters of the M agents, Gamma_t their gradients taken at psi_t,
alpha the step size and W = I - L (Liu et al., ICRA 2023; README, "Consensus")::

    CTA (order="cta"):  psi_{t+1} = W psi_t - alpha Gamma_t       mix after all backward passes,
                                                                  before the optimizer step
    ATC (order="atc"):  psi_{t+1} = W (psi_t - alpha Gamma_t)     mix after the optimizer step

ATC stays stable whenever each agent alone is stable; CTA can diverge even then (Tu & Sayed
2012). The paper uses CTA. "When" is :class:`~csar_torchrl.consensus.schedule.MixSchedule`:
iterations 0, every, 2 * every, ...

CTA needs every agent's gradient before the mix. A loop that copies the single-agent loop once
per agent (agent 0: backward, mix, step; agent 1: backward, mix, step; ...) mixes after one
agent's backward, before the others': the other agents then step on stale or missing
gradients (and the agents do not reach consensus). With a :class:`ConsensusMixer` the hook
detects it and raises (``stale_gradients="raise"``, the default) with the fix.
"""

from __future__ import annotations

import warnings
from typing import Literal

import torch

from .mixer import ConsensusMixer
from .schedule import MixSchedule

__all__ = ["CONSENSUS_ORDERS", "ConsensusHook"]

#: when a mix happens in an iteration: ``"cta"`` before the optimizer step (the paper),
#: ``"atc"`` after it (the one list of the orders: the hook, the CSAR loop and the config schema)
CONSENSUS_ORDERS = ("cta", "atc")


class ConsensusHook:
    """Runs ``mixer.mix()`` at the right point of a training iteration.

    Three ways to use it (pick one per hook):

    * **by hand** in a plain loop: call :meth:`before_step` after all agents' ``backward()``
      and before their optimizer steps, and :meth:`after_step` after all steps. Only the call
      matching ``order`` mixes (``before_step`` for CTA, ``after_step`` for ATC), so a loop can
      call both and switch order by configuration::

          for agent in agents: agent.loss(...).backward()
          hook.before_step()            # CTA mixes here
          for agent in agents: agent.optimizer.step()
          hook.after_step()             # ATC mixes here

    * **on torch optimizers** with :meth:`register_optimizer`: one optimizer over all agents'
      (or stacked) parameters, or M optimizers that each step once per iteration. CTA mixes in
      the step pre-hook of the first optimizer of a round, ATC in the post-hook of the last.
      For CTA every backward pass must be done before the first optimizer steps.
    * **on a TorchRL** ``Trainer`` with :meth:`register` (``hook.register(trainer)``, the
      ``TrainerHookBase`` protocol: ``register`` / ``state_dict`` / ``load_state_dict``): ATC is
      registered as the ``"post_optim"`` op, CTA as a step pre-hook on ``trainer.optimizer``
      (the Trainer has no op between backward and step).

    Args:
        mixer (ConsensusMixer): the mixer over the agents' parameters (or anything with a
            ``mix()`` method and a ``num_mixes`` count, e.g. a ``DistributedConsensusMixer``).
            The mixer owns the mix count (:attr:`num_mixes` reads it; topology schedules step
            with it), the hook the iteration count of its schedule; :meth:`state_dict` holds
            both, so one restore puts the schedule and the topology back in phase.

    Keyword Args:
        order (str): ``"cta"`` (default, the paper) or ``"atc"``.
        every (int): mix at iterations 0, every, 2 * every, ... (counted from 0: the first
            iteration mixes; :class:`~csar_torchrl.consensus.schedule.MixSchedule`, the same
            rule as :class:`~csar_torchrl.training.CSARLoop`). Default 1.
        stale_gradients (str): what a CTA mix does when some agents received no gradient since
            the last mix (or their optimizer already stepped on it) while others did (see
            :meth:`ConsensusMixer.agents_without_fresh_gradients`): ``"raise"`` (default) a
            ``RuntimeError`` naming the agents and the fix, ``"warn"``, or ``"ignore"``. Needs a
            mixer that tracks gradients (a :class:`ConsensusMixer` over modules); other mixers
            are not checked.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, Topology
        >>> nets = [nn.Linear(3, 1) for _ in range(2)]
        >>> opt = torch.optim.SGD([p for n in nets for p in n.parameters()], lr=0.1)
        >>> hook = ConsensusHook(ConsensusMixer(nets, Topology.complete(2)), order="atc")
        >>> handles = hook.register_optimizer(opt)
        >>> sum(n(torch.ones(1, 3)).sum() for n in nets).backward()
        >>> opt.step()                                   # step, then the hook mixes
        >>> torch.equal(nets[0].weight, nets[1].weight), hook.num_mixes
        (True, 1)
    """

    def __init__(
        self,
        mixer: ConsensusMixer,
        *,
        order: Literal["cta", "atc"] = "cta",
        every: int = 1,
        stale_gradients: Literal["raise", "warn", "ignore"] = "raise",
    ) -> None:
        self.check_order(order)
        if stale_gradients not in ("raise", "warn", "ignore"):
            raise ValueError(f"stale_gradients must be 'raise', 'warn' or 'ignore', got "
                             f"{stale_gradients!r}.")
        self.schedule = MixSchedule(every)
        if not callable(getattr(mixer, "mix", None)) or not hasattr(mixer, "num_mixes"):
            raise ValueError("mixer needs a mix() method and a num_mixes count. Fix: pass a "
                             "ConsensusMixer (or a DistributedConsensusMixer).")
        self.mixer = mixer
        self.order = order
        self.every = every
        self.stale_gradients = stale_gradients
        #: iterations ticked so far (0-based index of the next one): the schedule's phase
        self.num_iterations = 0
        self._handles: list = []
        self._round: set[int] = set()
        self._num_opts = 0

    @staticmethod
    def check_order(order: str) -> None:
        """Raises ``ValueError`` unless ``order`` is one of :data:`CONSENSUS_ORDERS`."""
        if order not in CONSENSUS_ORDERS:
            raise ValueError(
                f"order must be 'cta' (mix before the optimizer step, the paper) or 'atc' (mix "
                f"after it), got {order!r}."
            )

    # ------------------------------------------------------------------ by hand
    def before_step(self) -> None:
        """Call after every agent's backward, before any optimizer step. Mixes if CTA."""
        if self.order == "cta":
            self._tick()

    def after_step(self) -> None:
        """Call after every agent's optimizer step. Mixes if ATC."""
        self._consumed(None)  # the steps used the gradients
        if self.order == "atc":
            self._tick()

    def _consumed(self, optimizer: torch.optim.Optimizer | None) -> None:
        clear = getattr(self.mixer, "clear_gradient_flags", None)
        if clear is None:
            return
        if optimizer is None:
            clear()
        else:
            clear(self.mixer.agents_of(p for g in optimizer.param_groups for p in g["params"]))

    def __call__(self) -> None:
        """Same as :meth:`before_step` for CTA, :meth:`after_step` for ATC."""
        self._tick()

    @property
    def num_mixes(self) -> int:
        """Mixes done so far: the mixer's count (one owner, restored with the mixer)."""
        return int(self.mixer.num_mixes)

    @property
    def will_mix(self) -> bool:
        """Whether the current iteration (:attr:`num_iterations`, 0-based) mixes."""
        return self.schedule.mixes_at(self.num_iterations)

    def _tick(self) -> None:
        if self.will_mix:
            if self.order == "cta":
                self._check_gradients()
            self.mixer.mix()
        self.num_iterations += 1

    def _check_gradients(self) -> None:
        find = getattr(self.mixer, "agents_without_fresh_gradients", None)
        if self.stale_gradients == "ignore" or find is None:
            return
        m = int(getattr(self.mixer, "num_agents", 1))
        stale = find()
        if m < 2 or not stale or len(stale) == m:
            return  # every agent has a fresh gradient, or none has one (nothing stepped on)
        fresh = [i for i in range(m) if i not in stale]
        msg = (
            f"CTA mix at iteration {self.num_iterations} would step on stale gradients: "
            f"agent(s) {stale} received no gradient since the last mix, agent(s) {fresh} did. "
            "CTA computes psi_{t+1} = W psi_t - alpha Gamma_t and needs every agent's Gamma_t "
            "(taken at psi_t) before the mix; a loop that runs backward -> mix -> step once per "
            "agent mixes before the other agents' backward. Fix: run every agent's backward "
            "first, then hook.before_step() (or step the optimizers registered with "
            "hook.register_optimizer only after all backward passes), then every optimizer "
            "step and hook.after_step(); or use order='atc'."
        )
        if self.stale_gradients == "raise":
            raise RuntimeError(msg)
        warnings.warn(msg, stacklevel=4)

    # ------------------------------------------------------------------ torch optimizers
    def register_optimizer(self, *optimizers: torch.optim.Optimizer) -> list:
        """Attach to one optimizer, or to M optimizers that each step once per iteration.

        Returns:
            The hook handles (also kept; :meth:`remove` removes them).
        """
        if not optimizers:
            raise ValueError("no optimizer given. Fix: hook.register_optimizer(opt).")
        if len(optimizers) == 1 and isinstance(optimizers[0], (list, tuple)):
            optimizers = tuple(optimizers[0])
        if self._handles:
            raise RuntimeError("hook already registered. Fix: call hook.remove() first.")
        self._num_opts = len(optimizers)
        self._round.clear()
        for i, opt in enumerate(optimizers):
            if not isinstance(opt, torch.optim.Optimizer):
                raise ValueError(f"optimizer {i} is a {type(opt).__name__}, not an Optimizer.")
            self._handles.append(opt.register_step_pre_hook(self._make_pre(i)))
            self._handles.append(opt.register_step_post_hook(self._make_post(i)))
        return list(self._handles)

    def _make_pre(self, i: int):
        def pre(optimizer, args, kwargs):
            if i in self._round:
                raise RuntimeError(
                    f"optimizer {i} stepped twice before the other {self._num_opts - 1} "
                    "registered optimizers stepped once. Fix: step every agent's optimizer "
                    "exactly once per iteration, or call hook.before_step()/after_step() by hand."
                )
            if not self._round:
                self.before_step()
            self._round.add(i)

        return pre

    def _make_post(self, i: int):
        def post(optimizer, args, kwargs):
            self._consumed(optimizer)  # this optimizer's agents used their gradients
            if len(self._round) == self._num_opts:
                self._round.clear()
                self.after_step()

        return post

    def remove(self) -> None:
        """Remove all registered optimizer hooks."""
        for h in self._handles:
            h.remove()
        self._handles.clear()
        self._round.clear()

    # ------------------------------------------------------------------ TorchRL Trainer
    def register(self, trainer, name: str = "consensus") -> None:
        """Attach to a TorchRL ``Trainer`` (ATC: ``"post_optim"`` op; CTA: optimizer pre-hook)."""
        if self.order == "atc":
            trainer.register_op("post_optim", self.after_step)
        else:
            opt = getattr(trainer, "optimizer", None)
            if opt is None:
                raise ValueError(
                    "CTA needs the trainer's optimizer to mix between backward and step, but "
                    "trainer.optimizer is None. Fix: give the Trainer an optimizer or use "
                    "order='atc'."
                )
            self.register_optimizer(opt)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        """The schedule's iteration count and the mixer's state (its mix count)."""
        sd: dict = {"num_iterations": self.num_iterations}
        if hasattr(self.mixer, "state_dict"):
            sd["mixer"] = self.mixer.state_dict()
        return sd

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore the iteration count and the mixer (``every`` and topology schedules resume
        in phase)."""
        self.num_iterations = int(state_dict["num_iterations"])
        if "mixer" in state_dict and hasattr(self.mixer, "load_state_dict"):
            self.mixer.load_state_dict(state_dict["mixer"])

    def __repr__(self) -> str:
        return (f"ConsensusHook(order={self.order!r}, every={self.every}, "
                f"stale_gradients={self.stale_gradients!r}, mixer={self.mixer!r})")

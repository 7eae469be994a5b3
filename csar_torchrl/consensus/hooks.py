"""When to mix: combine-then-adapt (CTA, the paper) or adapt-then-combine (ATC).

With psi_t the stacked parameters of the M agents, Gamma_t their gradients taken at psi_t,
alpha the step size and W = I - L (DESIGN.md)::

    CTA (order="cta"):  psi_{t+1} = W psi_t - alpha Gamma_t       mix after all backward passes,
                                                                  before the optimizer step
    ATC (order="atc"):  psi_{t+1} = W (psi_t - alpha Gamma_t)     mix after the optimizer step

ATC stays stable whenever each agent alone is stable; CTA can diverge even then (Tu & Sayed
2012). The paper uses CTA.
"""

from __future__ import annotations

from typing import Literal

import torch

from .mixer import ConsensusMixer

__all__ = ["ConsensusHook"]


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
            ``mix()`` method, e.g. a ``DistributedConsensusMixer``).

    Keyword Args:
        order (str): ``"cta"`` (default, the paper) or ``"atc"``.
        every (int): mix on every ``every``-th iteration (the every-th, 2*every-th, ... call).
            Default 1.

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
    ) -> None:
        if order not in ("cta", "atc"):
            raise ValueError(
                f"order must be 'cta' (mix before the optimizer step, the paper) or 'atc' (mix "
                f"after it), got {order!r}."
            )
        if not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be an int >= 1, got {every!r}. Fix: every=1.")
        if not callable(getattr(mixer, "mix", None)):
            raise ValueError("mixer needs a mix() method. Fix: pass a ConsensusMixer.")
        self.mixer = mixer
        self.order = order
        self.every = every
        self.num_iterations = 0
        self.num_mixes = 0
        self._handles: list = []
        self._round: set[int] = set()
        self._num_opts = 0

    # ------------------------------------------------------------------ by hand
    def before_step(self) -> None:
        """Call after every agent's backward, before any optimizer step. Mixes if CTA."""
        if self.order == "cta":
            self._tick()

    def after_step(self) -> None:
        """Call after every agent's optimizer step. Mixes if ATC."""
        if self.order == "atc":
            self._tick()

    def __call__(self) -> None:
        """Same as :meth:`before_step` for CTA, :meth:`after_step` for ATC."""
        self._tick()

    def _tick(self) -> None:
        self.num_iterations += 1
        if self.num_iterations % self.every == 0:
            self.mixer.mix()
            self.num_mixes += 1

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
        """Counters (iterations, mixes) and the mixer's counter."""
        sd = {"num_iterations": self.num_iterations, "num_mixes": self.num_mixes}
        if hasattr(self.mixer, "state_dict"):
            sd["mixer"] = self.mixer.state_dict()
        return sd

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore the counters (``every`` and topology schedules resume in phase)."""
        self.num_iterations = int(state_dict["num_iterations"])
        self.num_mixes = int(state_dict["num_mixes"])
        if "mixer" in state_dict and hasattr(self.mixer, "load_state_dict"):
            self.mixer.load_state_dict(state_dict["mixer"])

    def __repr__(self) -> str:
        return f"ConsensusHook(order={self.order!r}, every={self.every}, mixer={self.mixer!r})"

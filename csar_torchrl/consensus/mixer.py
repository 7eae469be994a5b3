"""The consensus mixing step over M agents' parameters, psi <- ((I - L) kron I) psi.

:class:`ConsensusMixer` mixes every floating-point parameter (and, optionally, floating-point
buffer) of M agents *in place*, in the agents' own storage: column blocks of the agents'
tensors are gathered into an ``[M, L]`` scratch matrix, multiplied by ``W`` and copied back
(:class:`~csar_torchrl.consensus.layout.ParameterLayout`). Nothing is re-pointed, so every alias
of an agent's storage -- the Parameter objects an optimizer holds, the BatchNorm statistics a
stock TorchRL ``DQNLoss`` keeps in its own ``value_network_params``, a target updater, a
collector's policy -- reads the mixed values, whether it was built before or after the mixer.

:func:`~csar_torchrl.consensus.functional.consensus_step` is the same transform, functional, on
a stacked parameter TensorDict; the checks on the M agents are
:mod:`csar_torchrl.consensus.agent_checks`. (About 440 lines, 130 of them docstrings: the class's
runnable Example and the contracts of :meth:`ConsensusMixer.verify` and the CTA gradient checks.)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import torch
from torch import nn

from . import agent_checks
from .finite import NonFiniteAgentError, find_nonfinite, nonfinite_message
from .functional import mixing_matrix_power
from .layout import ParameterLayout, named_module_tensors
from .stale_copies import diverged_copies
from .topology import Topology
from .topology_schedule import TopologySchedule

if TYPE_CHECKING:
    from tensordict import TensorDict, TensorDictBase

__all__ = ["ConsensusMixer"]

_DEFAULT_BLOCK_BYTES = 1 << 20  # [M, L] scratch per block: in+out blocks stay in a 2 MiB L2


class ConsensusMixer:
    """Mixes M agents' parameters in place with ``W = I - L``: ``psi <- (W kron I) psi``.

    Every floating-point parameter (and floating-point buffer, with ``include_buffers``) of
    every agent is mixed *in its own storage*: blocks of the agents' tensors are gathered into
    a scratch ``[M, L]`` matrix, multiplied by ``W ** steps`` and copied back. The tensors are
    never replaced or re-pointed, so anything that shares their storage reads the mixed values,
    in whatever order it was built: optimizers, a stock TorchRL ``DQNLoss`` (which keeps its own
    tensor objects for the BatchNorm statistics, sharing the net's storage), collectors, target
    updaters. Gradients and optimizer state are never touched; integer buffers
    (``num_batches_tracked``) are never mixed. Tensors are looked up by name at every mix, so
    ``module.to(...)`` or ``load_state_dict(..., assign=True)`` after the mixer is fine for the
    agents themselves; whether a loss module still reads the agent's tensors after such a
    change is what :meth:`verify` checks.

    For CTA (mix between backward and optimizer step), the mixer records, per agent, whether
    a gradient was accumulated into its parameters since the last mix
    (:meth:`agents_without_fresh_gradients`); :class:`~csar_torchrl.consensus.ConsensusHook`
    uses it to refuse a CTA mix that would step on stale gradients.

    Args:
        modules_or_stacked_params: a sequence of M ``nn.Module`` with identical structure (the
            agents' online networks), or a TensorDict with leading dim M (e.g.
            ``TensorDict.from_modules(*modules, as_module=True)``; its leaves are mixed in
            place). For a TensorDict, ``nn.Parameter`` leaves are parameters and the other
            floating leaves buffers; if no leaf is an ``nn.Parameter`` all count as parameters.
        topology (Topology or TopologySchedule or callable): the graph; a schedule
            (``step -> Topology``) is evaluated at every mix with the mix counter
            (:attr:`num_mixes`) unless :meth:`mix` is given ``step``.

    Keyword Args:
        include_buffers (bool): also mix floating-point buffers (BatchNorm running mean/var).
            Default ``True``.
        steps (int): consensus iterations per :meth:`mix` (applied as ``W ** steps``).
            Default 1.
        block_bytes (int): size of the ``[M, L]`` scratch block that ``W @ block`` works on.
            Default 1 MiB (larger blocks: fewer Python calls per mix; see
            ``benchmarks/bench_consensus.py``).
        loss_modules (sequence of nn.Module, optional): one module per agent that reads the
            agent's parameters (e.g. each agent's ``DQNLoss``); :meth:`verify` checks them by
            default.
        check_finite (bool): before a mix that writes (``W ** steps`` is not the identity),
            check that every mixed value of every agent is finite and otherwise raise
            :class:`~csar_torchrl.consensus.NonFiniteAgentError` with nothing written (one NaN
            would reach every agent in one mix). Default ``True``.
        agent_names (sequence of str, optional): one name per agent (e.g. the robots), used in
            error messages.

    Raises:
        NonFiniteAgentError: from :meth:`mix` when an agent holds NaN or inf; the message
            names the agent and the tensor; no agent was changed.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from torchrl.modules import QValueActor
        >>> from torchrl.objectives import DQNLoss
        >>> from csar_torchrl.consensus import ConsensusMixer, Topology
        >>> nets = [nn.Sequential(nn.Linear(2, 3), nn.BatchNorm1d(3)) for _ in range(2)]
        >>> _ = nets[1][1].running_mean.fill_(1.0)
        >>> losses = [DQNLoss(QValueActor(n, in_keys=["observation"], action_space="categorical"),
        ...                   action_space="categorical") for n in nets]
        >>> mixer = ConsensusMixer(nets, Topology.complete(2), loss_modules=losses)
        >>> mixer.mix()
        >>> mean = losses[0].value_network_params["module", "0", "module", "1", "running_mean"]
        >>> mean.tolist()                       # the loss built before the mixer reads the mix
        [0.5, 0.5, 0.5]
        >>> mixer.verify()                      # raises if a loss reads a diverged copy
    """

    def __init__(
        self,
        modules_or_stacked_params: Sequence[nn.Module] | TensorDictBase,
        topology: Topology | TopologySchedule,
        *,
        include_buffers: bool = True,
        steps: int = 1,
        block_bytes: int = _DEFAULT_BLOCK_BYTES,
        loss_modules: Sequence[nn.Module] | None = None,
        check_finite: bool = True,
        agent_names: Sequence[str] | None = None,
    ) -> None:
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}. Fix: steps=1.")
        if block_bytes < 1:
            raise ValueError(f"block_bytes must be >= 1, got {block_bytes}.")
        self.include_buffers = include_buffers
        self.steps = steps
        self.block_bytes = int(block_bytes)
        self.num_mixes = 0
        self._w_cache: dict = {}
        self._scratch: dict = {}
        self._grad_hooks: list = []
        self._fresh: list[bool] = []
        self._stacked = agent_checks.is_tensordict(modules_or_stacked_params)
        if self._stacked:
            self._td = modules_or_stacked_params
            self._modules: list[nn.Module] = []
            self._num_agents = self._bind_tensordict(modules_or_stacked_params)
        elif isinstance(modules_or_stacked_params, nn.Module):
            raise ValueError(
                "got a single nn.Module. Fix: pass a list of the M agents' modules, e.g. "
                "ConsensusMixer([agent.net for agent in agents], topology), or a stacked "
                "TensorDict with leading dim M."
            )
        else:
            self._modules = list(modules_or_stacked_params)
            self._num_agents = self._bind_modules(self._modules)
            self._track_gradients()
        self.topology = topology
        self.loss_modules = None if loss_modules is None else self._check_losses(loss_modules)
        self.check_finite = bool(check_finite)
        if agent_names is not None and len(agent_names) != self._num_agents:
            raise ValueError(f"agent_names must give {self._num_agents} names, one per agent, "
                             f"got {len(agent_names)}.")
        self.agent_names = None if agent_names is None else [str(n) for n in agent_names]

    # ------------------------------------------------------------------ set-up
    def _block_numel(self, element_size: int) -> int:
        return max(1, self.block_bytes // (self._rows() * element_size))

    def _rows(self) -> int:
        return self._m

    def _bind_modules(self, modules: list[nn.Module]) -> int:
        agent_checks.check_modules(modules)
        self._m = m = len(modules)
        per_agent = [self._named(mod) for mod in modules]
        agent_checks.check_agent_tensors(per_agent)
        ref = per_agent[0]
        self._layout = self._make_layout(list(ref), ref, stacked=False)
        return m

    def _named(self, module: nn.Module) -> dict[str, torch.Tensor]:
        return named_module_tensors(module, include_buffers=self.include_buffers)

    def _make_layout(self, names, ref, *, stacked: bool) -> ParameterLayout:
        size = max((t.element_size() for t in ref.values()), default=4)
        return ParameterLayout(names, ref, num_rows=self._m, stacked=stacked,
                               block_numel=self._block_numel(size))

    def _td_named(self) -> dict[str, torch.Tensor]:
        return agent_checks.stacked_tensors(self._td)

    def _bind_tensordict(self, td: TensorDictBase) -> int:
        agent_checks.check_stacked(td)
        self._m = td.batch_size[0]
        leaves = self._td_named()
        names = agent_checks.stacked_mixed_names(leaves, include_buffers=self.include_buffers)
        self._layout = self._make_layout(names, {k: leaves[k] for k in names}, stacked=True)
        return self._m

    def _check_losses(self, loss_modules) -> list[nn.Module]:
        if self._stacked:
            raise ValueError(
                "loss_modules needs the agents as modules; a stacked TensorDict has one set of "
                "[M, ...] leaves. Fix: pass loss_modules=None and mixer.verify([module]).")
        mods = list(loss_modules)
        if len(mods) != self._num_agents or not all(isinstance(x, nn.Module) for x in mods):
            raise ValueError(
                f"loss_modules must be {self._num_agents} nn.Modules, one per agent in the "
                f"agents' order, got {len(mods)} objects.")
        return mods

    def _track_gradients(self) -> None:
        # One post-accumulate-grad hook per parameter: agent m's flag is set when any of its
        # parameters receives a gradient; a mix clears all flags.
        self._fresh = [False] * self._num_agents
        for i, mod in enumerate(self._modules):
            for p in mod.parameters():
                if p.requires_grad:
                    self._grad_hooks.append(p.register_post_accumulate_grad_hook(
                        lambda _p, i=i: self._fresh.__setitem__(i, True)))

    # ------------------------------------------------------------------ properties
    @property
    def num_agents(self) -> int:
        """M."""
        return self._num_agents

    @property
    def topology(self) -> Topology | TopologySchedule:
        """The topology or schedule used by :meth:`mix` (assignable)."""
        return self._topology

    @topology.setter
    def topology(self, topology) -> None:
        if isinstance(topology, Topology):
            n = topology.num_agents
        elif isinstance(topology, TopologySchedule) or callable(topology):
            n = getattr(topology, "num_agents", None)
        else:
            raise ValueError(
                f"topology must be a Topology or TopologySchedule, got {type(topology).__name__}."
                " Fix: e.g. Topology.ring(M)."
            )
        if n is not None and n != self._num_agents:
            raise ValueError(
                f"topology has {n} agents but the mixer holds {self._num_agents}. Fix: build "
                f"the topology for M={self._num_agents}, e.g. Topology.ring({self._num_agents})."
            )
        self._topology = topology
        self._w_cache.clear()

    @property
    def numel_per_agent(self) -> int:
        """Number of mixed scalars per agent (N summed over dtypes)."""
        return self._layout.numel

    @property
    def mixed_names(self) -> list[str]:
        """Names of the mixed tensors (``"param:..."`` / ``"buffer:..."`` for modules)."""
        return self._layout.names

    def _current(self) -> list[dict[str, torch.Tensor]]:
        if self._stacked:
            return [self._td_named()]
        return [self._named(mod) for mod in self._modules]

    @torch.no_grad()
    def stacked(self) -> TensorDict:
        """A TensorDict (batch ``[M]``) holding a *copy* of the mixed tensors, keyed by name."""
        from tensordict import TensorDict

        cur = self._current()
        if self._stacked:
            out = {k: cur[0][k].detach().clone() for k in self.mixed_names}
        else:
            out = {k: torch.stack([c[k].detach() for c in cur]) for k in self.mixed_names}
        return TensorDict(out, batch_size=[self._num_agents])

    def topology_at(self, step: int | None = None) -> Topology:
        """The topology the next :meth:`mix` uses (at ``step``, default :attr:`num_mixes`)."""
        t = self._topology
        if isinstance(t, Topology):
            return t
        topo = t(self.num_mixes if step is None else step)
        if not isinstance(topo, Topology) or topo.num_agents != self._num_agents:
            raise ValueError(
                f"topology schedule gave {topo!r} for M={self._num_agents} agents. Fix: the "
                "schedule must return a Topology over all M agents."
            )
        return topo

    def _weights(self, topo: Topology, dtype: torch.dtype, device: torch.device):
        key = (topo, dtype, device)
        w = self._w_cache.get(key)
        if w is None:
            w64 = mixing_matrix_power(topo, self.steps)
            if torch.equal(w64, torch.eye(self._num_agents, dtype=torch.float64)):
                w = False  # identity: nothing to do
            else:
                w = w64.to(device=device, dtype=dtype)
            if len(self._w_cache) > 64:
                self._w_cache.clear()
            self._w_cache[key] = w
        return None if w is False else w

    # ------------------------------------------------------------------ the consensus step
    @torch.no_grad()
    def mix(self, topology: Topology | None = None, *, step: int | None = None) -> None:
        """One consensus step in place: ``psi_m <- sum_k (W ** steps)_mk psi_k`` for every agent.

        Args:
            topology (Topology, optional): use this graph for this call only.

        Keyword Args:
            step (int, optional): evaluate a topology schedule at this step instead of
                :attr:`num_mixes`.

        Raises:
            NonFiniteAgentError: an agent holds NaN or inf (with ``check_finite``); raised
                before anything is written, so every agent (and :attr:`num_mixes`) is as
                before the call.
        """
        topo = topology if topology is not None else self.topology_at(step)
        if topo.num_agents != self._num_agents:
            raise ValueError(
                f"topology has {topo.num_agents} agents, mixer holds {self._num_agents}."
            )

        def weights(g):
            return self._weights(topo, g.dtype, g.device)

        if any(weights(g) is not None for g in self._layout.groups):
            current = self._current()
            if self.check_finite:
                self._refuse_nonfinite(current)
            self._layout.mix_rows(current, weights, self._scratch)
        self._fresh = [False] * len(self._fresh)
        self.num_mixes += 1

    def _refuse_nonfinite(self, current: list[dict[str, torch.Tensor]]) -> None:
        bad = find_nonfinite(current, self.mixed_names,
                             num_rows=self._num_agents if self._stacked else None)
        if bad:
            raise NonFiniteAgentError(
                nonfinite_message(bad, who="agent", names=self.agent_names,
                                  where=f"mix {self.num_mixes}"), agents=bad)

    def agents_without_fresh_gradients(self) -> list[int]:
        """Agents none of whose parameters received a gradient since the last :meth:`mix`.

        A CTA mix (between backward and optimizer step) needs every agent's gradient
        ``Gamma_t`` taken at ``psi_t``: an agent listed here would step on a stale (or no)
        gradient. Agents whose gradients were all reset to ``None`` since they were
        accumulated are listed too. Always ``[]`` for stacked-TensorDict input (the agents share
        one leaf per tensor, so their gradients cannot be told apart).
        """
        if self._stacked:
            return []
        out = []
        for i, mod in enumerate(self._modules):
            if not self._fresh[i] or all(p.grad is None for p in mod.parameters()):
                out.append(i)
        return out

    def clear_gradient_flags(self, agents: Iterable[int] | None = None) -> None:
        """Marks the agents' gradients as used (an optimizer stepped on them); default all."""
        for i in range(len(self._fresh)) if agents is None else agents:
            self._fresh[i] = False

    def agents_of(self, tensors: Iterable[torch.Tensor]) -> set[int]:
        """Indices of the agents that own any of ``tensors`` (e.g. an optimizer's params)."""
        owner = {id(p): i for i, mod in enumerate(self._modules) for p in mod.parameters()}
        return {owner[id(t)] for t in tensors if id(t) in owner}

    def verify(self, modules: Sequence[nn.Module] | nn.Module | None = None) -> None:
        """Checks that every module reads the agents' mixed tensors, not a diverged copy.

        For each given module (one per agent, in the agents' order; default the
        ``loss_modules`` given to the constructor), every mixed tensor of the agent must be
        found in the module (under any prefix, e.g. a ``DQNLoss``'s
        ``value_network_params.module.0.module.``) and share the agent's storage. Copies under
        a ``target_*`` prefix (a delayed target network) are skipped: they lag by design.

        Args:
            modules: one module per agent (a stacked mixer takes one module holding the
                ``[M, ...]`` tensors).

        Raises:
            RuntimeError: a module reads its own copy of a mixed tensor (it will not see the
                mixes) or does not hold the agent's tensors; the message names the tensor,
                the difference and the fix.
        """
        if modules is None:
            modules = self.loss_modules
            if modules is None:
                return
        if isinstance(modules, nn.Module):
            modules = [modules]
        modules = list(modules)
        want = 1 if self._stacked else self._num_agents
        if len(modules) != want:
            raise ValueError(
                f"verify() needs {want} module(s), one per agent in the agents' order, got "
                f"{len(modules)}.")
        names = self.mixed_names
        for i, (mod, named) in enumerate(zip(modules, self._current(), strict=True)):
            problems = diverged_copies({n: named[n] for n in names}, mod)
            if problems:
                raise RuntimeError(
                    f"agent {i}: {type(mod).__name__} does not read the mixed values -- "
                    f"{problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1
                                        else "") + ". Fix: build the loss from the agent's own "
                    "network and do not replace the network's tensors afterwards (module.to() "
                    "with a device/dtype change or load_state_dict(assign=True) create new "
                    "tensors the loss does not hold); rebuild the loss module after such a "
                    "change. The mixer writes in place, so any order of construction is fine."
                )

    @torch.no_grad()
    def disagreement(self) -> float:
        """``||psi - mean_m psi_m||_2`` over all mixed tensors (0 when the agents agree)."""
        total = 0.0
        for f in self.stacked().values(True, True):
            f = f.double().reshape(self._num_agents, -1)
            total += float(((f - f.mean(0, keepdim=True)) ** 2).sum())
        return total**0.5

    def remove_hooks(self) -> None:
        """Removes the gradient hooks the mixer put on the agents' parameters."""
        for h in self._grad_hooks:
            h.remove()
        self._grad_hooks.clear()

    def state_dict(self) -> dict:
        """The mix counter (the parameters themselves live in the agents' state dicts)."""
        return {"num_mixes": self.num_mixes}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore the mix counter (so a topology schedule resumes where it stopped)."""
        self.num_mixes = int(state_dict.get("num_mixes", 0))

    def __repr__(self) -> str:
        return (
            f"ConsensusMixer(num_agents={self._num_agents}, numel_per_agent="
            f"{self.numel_per_agent}, tensors={len(self.mixed_names)}, steps={self.steps}, "
            f"include_buffers={self.include_buffers}, topology={self._topology!r})"
        )

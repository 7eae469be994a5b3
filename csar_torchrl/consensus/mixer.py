"""The consensus mixing step over M agents' parameters, psi <- ((I - L) kron I) psi.

:class:`ConsensusMixer` moves every floating-point parameter (and, optionally, floating-point
buffer) of M agents into one contiguous ``[M, N]`` buffer per dtype/device; each agent's tensors
become views into its row (``param.data = flat[m, off:off + n].view(shape)``). The Parameter
objects stay the same, so optimizers, TorchRL losses, collectors and target updaters built
before or after the mixer keep working, and one mix is one ``W @ flat`` per buffer (done in
cache-sized column blocks), not a Python loop over M x n tensors.

:func:`consensus_step` is the same transform, functional, on a stacked parameter TensorDict.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch
from torch import nn

from .topology import Topology, TopologySchedule

if TYPE_CHECKING:
    from tensordict import TensorDict, TensorDictBase

__all__ = ["ConsensusMixer", "consensus_step", "mixing_matrix_power"]

_DEFAULT_BLOCK_BYTES = 1 << 18  # per-block scratch size; keeps W @ block in cache


def _is_tensordict(x) -> bool:
    # tensordict is imported lazily (a process that only mixes modules, e.g. a distributed
    # worker, never pays for it); an object can only be a TensorDict once tensordict is loaded.
    td = sys.modules.get("tensordict")
    return td is not None and isinstance(x, td.TensorDictBase)


def mixing_matrix_power(topology_or_w, steps: int = 1) -> torch.Tensor:
    """``W ** steps`` in float64 from a :class:`Topology` or an M x M matrix.

    Examples:
        >>> from csar_torchrl.consensus import Topology, mixing_matrix_power
        >>> mixing_matrix_power(Topology.line(2), 2)
        tensor([[0.5000, 0.5000],
                [0.5000, 0.5000]], dtype=torch.float64)
    """
    if isinstance(topology_or_w, Topology):
        w = topology_or_w.mixing_matrix
    else:
        w = torch.as_tensor(topology_or_w).detach().to("cpu", torch.float64)
        if w.ndim != 2 or w.shape[0] != w.shape[1]:
            raise ValueError(
                f"mixing matrix must be M x M, got shape {tuple(w.shape)}. Fix: pass "
                "Topology(...).mixing_matrix or a Topology."
            )
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}.")
    return torch.linalg.matrix_power(w, steps)


def consensus_step(
    params: TensorDictBase | torch.Tensor,
    W: Topology | torch.Tensor,
    *,
    steps: int = 1,
    inplace: bool = False,
) -> TensorDictBase | torch.Tensor:
    """Functional consensus transform: ``psi_m <- sum_k W_mk psi_k`` on every leaf.

    Args:
        params (TensorDictBase or Tensor): stacked parameters with leading dim M, e.g.
            ``TensorDict.from_modules(*agents)``. Integer and bool leaves are returned
            unchanged.
        W (Topology or Tensor): the mixing matrix ``I - L`` (M x M) or a :class:`Topology`.

    Keyword Args:
        steps (int): apply ``W`` this many times (as ``W ** steps``). Default 1.
        inplace (bool): write the result into ``params`` (under ``no_grad``) instead of returning
            a new TensorDict. Default ``False`` (out of place, differentiable).

    Returns:
        The mixed parameters (``params`` itself when ``inplace``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from csar_torchrl.consensus import Topology, consensus_step
        >>> psi = TensorDict({"w": torch.tensor([[0.0], [3.0]])}, batch_size=[2])
        >>> consensus_step(psi, Topology.complete(2))["w"].flatten().tolist()
        [1.5, 1.5]
    """
    wk = mixing_matrix_power(W, steps)
    m = wk.shape[0]

    def _mix(x: torch.Tensor) -> torch.Tensor:
        if not (x.is_floating_point() or x.is_complex()):
            return x
        if x.shape[:1] != (m,):
            raise ValueError(
                f"leaf of shape {tuple(x.shape)} has no leading agent dim of size M={m}. Fix: "
                "stack the agents' parameters first, e.g. TensorDict.from_modules(*modules)."
            )
        w = wk.to(device=x.device, dtype=x.dtype)
        out = (w @ x.reshape(m, -1)).view_as(x)
        if inplace:
            with torch.no_grad():
                x.copy_(out)
            return x
        return out

    if isinstance(params, torch.Tensor):
        return _mix(params)
    if inplace:
        for key in params.keys(include_nested=True, leaves_only=True):
            _mix(params.get(key))
        return params
    return params.apply(_mix)


@dataclass
class _Entry:
    name: str
    shape: torch.Size
    numel: int
    offset: int
    tensors: list  # the M tensor objects (or one stacked leaf for TensorDict input)


@dataclass
class _Group:
    dtype: torch.dtype
    device: torch.device
    entries: list = field(default_factory=list)
    numel: int = 0
    flat: torch.Tensor | None = None
    scratch: torch.Tensor | None = None


def _describe(t: torch.Tensor) -> str:
    return f"shape={tuple(t.shape)}, dtype={t.dtype}, device={t.device}"


class ConsensusMixer:
    """Mixes M agents' parameters in place with ``W = I - L``: ``psi <- (W kron I) psi``.

    On construction every floating-point parameter (and floating-point buffer, with
    ``include_buffers``) of every agent is copied into one contiguous ``[M, N]`` buffer per
    dtype/device, and the agent's tensor is re-pointed to its slice (``p.data = view``). The
    tensor *objects* are unchanged, so anything holding them (optimizers, TorchRL ``DQNLoss``,
    collectors, target updaters) sees the mixed values; gradients and optimizer state are never
    touched; integer buffers (``num_batches_tracked``) are never mixed.

    Build the mixer after moving the agents to their device: ``module.to(...)`` or
    ``load_state_dict(..., assign=True)`` afterwards replace the tensors' storage and detach
    them from the stacked buffer (:meth:`mix` checks the first tensor of every agent and raises;
    :meth:`verify` checks all). Plain ``load_state_dict`` copies in place and is fine.

    Args:
        modules_or_stacked_params: a sequence of M ``nn.Module`` with identical structure (the
            agents' online networks), or a TensorDict with leading dim M (e.g.
            ``TensorDict.from_modules(*modules, as_module=True)``; its leaves are re-pointed the
            same way). For a TensorDict, ``nn.Parameter`` leaves are parameters and the other
            floating leaves buffers; if no leaf is an ``nn.Parameter`` all count as parameters.
        topology (Topology or TopologySchedule or callable): the graph; a schedule
            (``step -> Topology``) is evaluated at every mix with the mix counter
            (:attr:`num_mixes`) unless :meth:`mix` is given ``step``.

    Keyword Args:
        include_buffers (bool): also mix floating-point buffers (BatchNorm running mean/var).
            Default ``True``.
        steps (int): consensus iterations per :meth:`mix` (applied as ``W ** steps``).
            Default 1.
        block_bytes (int): size of the column block that ``W @ block`` works on (cache
            blocking). Default 256 KiB.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from csar_torchrl.consensus import ConsensusMixer, Topology
        >>> nets = [nn.Linear(2, 1) for _ in range(3)]
        >>> opt = torch.optim.SGD([p for n in nets for p in n.parameters()], lr=0.1)
        >>> mixer = ConsensusMixer(nets, Topology.complete(3))
        >>> mixer.mix()
        >>> torch.allclose(nets[0].weight, nets[2].weight)
        True
        >>> opt.param_groups[0]["params"][0] is nets[0].weight      # identity kept
        True
    """

    def __init__(
        self,
        modules_or_stacked_params: Sequence[nn.Module] | TensorDictBase,
        topology: Topology | TopologySchedule,
        *,
        include_buffers: bool = True,
        steps: int = 1,
        block_bytes: int = _DEFAULT_BLOCK_BYTES,
    ) -> None:
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}. Fix: steps=1.")
        if block_bytes < 1:
            raise ValueError(f"block_bytes must be >= 1, got {block_bytes}.")
        self.include_buffers = include_buffers
        self.steps = steps
        self.block_bytes = int(block_bytes)
        self.num_mixes = 0
        self._groups: dict[tuple, _Group] = {}
        self._w_cache: dict = {}
        self._stacked = _is_tensordict(modules_or_stacked_params)
        if self._stacked:
            self._num_agents = self._bind_tensordict(modules_or_stacked_params)
        elif isinstance(modules_or_stacked_params, nn.Module):
            raise ValueError(
                "got a single nn.Module. Fix: pass a list of the M agents' modules, e.g. "
                "ConsensusMixer([agent.net for agent in agents], topology), or a stacked "
                "TensorDict with leading dim M."
            )
        else:
            self._num_agents = self._bind_modules(list(modules_or_stacked_params))
        self.topology = topology

    # ------------------------------------------------------------------ set-up
    def _collect(self, module: nn.Module) -> list[tuple[str, torch.Tensor, bool]]:
        items = [(f"param:{n}", p, True) for n, p in module.named_parameters()]
        items += [(f"buffer:{n}", b, False) for n, b in module.named_buffers()]
        return items

    def _bind_modules(self, modules: list[nn.Module]) -> int:
        if not modules:
            raise ValueError("no modules given. Fix: pass the M agents' modules (M >= 1).")
        for i, mod in enumerate(modules):
            if not isinstance(mod, nn.Module):
                raise ValueError(
                    f"agent {i} is a {type(mod).__name__}, not an nn.Module. Fix: pass the "
                    "agents' networks, or one stacked TensorDict."
                )
        m = len(modules)
        per_agent = [self._collect(mod) for mod in modules]
        ref = per_agent[0]
        ref_names = [n for n, _, _ in ref]
        for i in range(1, m):
            names = [n for n, _, _ in per_agent[i]]
            if names != ref_names:
                missing = sorted(set(ref_names) - set(names))
                extra = sorted(set(names) - set(ref_names))
                raise ValueError(
                    f"agent {i} has a different parameter structure from agent 0 (missing "
                    f"{missing[:5]}, extra {extra[:5]}). Fix: consensus needs M copies of the "
                    "same architecture; build every agent from the same constructor and config."
                )
            for (name, t0, _), (_, ti, _) in zip(ref, per_agent[i], strict=True):
                if t0.shape != ti.shape or t0.dtype != ti.dtype or t0.device != ti.device:
                    raise ValueError(
                        f"agent {i} tensor {name!r} ({_describe(ti)}) differs from agent 0 "
                        f"({_describe(t0)}). Fix: same architecture, dtype and device for all "
                        "agents (for agents on different machines or devices use "
                        "DistributedConsensusMixer)."
                    )
        seen: dict[int, tuple[int, str]] = {}
        for i, items in enumerate(per_agent):
            for name, t, _ in items:
                key = id(t)
                if key in seen and seen[key][0] != i:
                    raise ValueError(
                        f"agents {seen[key][0]} and {i} share the same tensor object ({name!r}). "
                        "Fix: every agent needs its own copy (copy.deepcopy(net))."
                    )
                seen[key] = (i, name)
        for j, (name, t0, is_param) in enumerate(ref):
            if not self._mixable(t0, is_param):
                continue
            self._add_entry(name, t0, [items[j][1] for items in per_agent])
        self._allocate(m, stacked=False)
        return m

    def _mixable(self, t: torch.Tensor, is_param: bool) -> bool:
        if not t.is_floating_point():
            return False
        return is_param or self.include_buffers

    def _add_entry(self, name: str, t0: torch.Tensor, tensors: list, stacked_shape=None) -> None:
        key = (t0.dtype, t0.device)
        g = self._groups.setdefault(key, _Group(t0.dtype, t0.device))
        shape = stacked_shape if stacked_shape is not None else t0.shape
        n = shape.numel()
        g.entries.append(_Entry(name, shape, n, g.numel, tensors))
        g.numel += n

    def _bind_tensordict(self, td: TensorDictBase) -> int:
        from tensordict import LazyStackedTensorDict

        if isinstance(td, LazyStackedTensorDict):
            raise ValueError(
                "got a lazily stacked TensorDict, whose leaves are not stacked tensors. Fix: "
                "use a dense stack, e.g. TensorDict.from_modules(*modules, as_module=True) "
                "(lazy_stack=False) or torch.stack(tds).contiguous()."
            )
        if td.batch_dims < 1:
            raise ValueError(
                "stacked params need a leading batch dim M (one row per agent). Fix: "
                "TensorDict.from_modules(*modules) gives batch_size [M]."
            )
        m = td.batch_size[0]
        keys = list(td.keys(include_nested=True, leaves_only=True))
        leaves = [td.get(k) for k in keys]
        any_param = any(isinstance(x, nn.Parameter) for x in leaves)
        for k, x in zip(keys, leaves, strict=True):
            is_param = isinstance(x, nn.Parameter) or not any_param
            if not self._mixable(x, is_param):
                continue
            name = ".".join(k) if isinstance(k, tuple) else k
            self._add_entry(name, x, [x], stacked_shape=x.shape[1:])
        self._allocate(m, stacked=True)
        return m

    def _allocate(self, m: int, *, stacked: bool) -> None:
        with torch.no_grad():
            for g in self._groups.values():
                g.flat = torch.empty(m, g.numel, dtype=g.dtype, device=g.device)
                for e in g.entries:
                    sl = g.flat[:, e.offset : e.offset + e.numel]
                    if stacked:
                        (leaf,) = e.tensors
                        sl.copy_(leaf.detach().reshape(m, -1))
                        leaf.data = sl.view(m, *e.shape)
                    else:
                        for i, t in enumerate(e.tensors):
                            sl[i].copy_(t.detach().reshape(-1))
                            t.data = sl[i].view(e.shape)
                block = max(1, self.block_bytes // (m * g.flat.element_size()))
                g.scratch = torch.empty(m * min(block, max(g.numel, 1)), dtype=g.dtype,
                                        device=g.device)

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
    def flat_buffers(self) -> dict[tuple[torch.dtype, torch.device], torch.Tensor]:
        """The stacked ``[M, N]`` storage, one per (dtype, device). Writes reach the agents."""
        return {k: g.flat for k, g in self._groups.items()}

    @property
    def numel_per_agent(self) -> int:
        """Number of mixed scalars per agent (N summed over dtypes)."""
        return sum(g.numel for g in self._groups.values())

    @property
    def mixed_names(self) -> list[str]:
        """Names of the mixed tensors (``"param:..."`` / ``"buffer:..."`` for modules)."""
        return [e.name for g in self._groups.values() for e in g.entries]

    def stacked(self) -> TensorDict:
        """A TensorDict (batch ``[M]``) of views of the stacked storage, keyed by tensor name."""
        from tensordict import TensorDict

        out = {}
        for g in self._groups.values():
            for e in g.entries:
                out[e.name] = g.flat[:, e.offset : e.offset + e.numel].view(-1, *e.shape)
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

    def _weights(self, topo: Topology, group: _Group) -> torch.Tensor | None:
        key = (topo, group.dtype, group.device)
        w = self._w_cache.get(key)
        if w is None:
            w64 = mixing_matrix_power(topo, self.steps)
            if torch.equal(w64, torch.eye(self._num_agents, dtype=torch.float64)):
                w = False  # identity: nothing to do
            else:
                w = w64.to(device=group.device, dtype=group.dtype)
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
        """
        topo = topology if topology is not None else self.topology_at(step)
        if topo.num_agents != self._num_agents:
            raise ValueError(
                f"topology has {topo.num_agents} agents, mixer holds {self._num_agents}."
            )
        self._check_bound()
        for g in self._groups.values():
            w = self._weights(topo, g)
            if w is None or g.numel == 0:
                continue
            self._mix_flat(g, w)
        self.num_mixes += 1

    def _mix_flat(self, g: _Group, w: torch.Tensor) -> None:
        # psi <- W psi over column blocks: each block is read once, W @ block lands in a
        # cache-resident scratch, then is written back; memory traffic ~ one copy of flat.
        m, n = g.flat.shape
        block = g.scratch.numel() // m
        for c0 in range(0, n, block):
            c1 = min(n, c0 + block)
            out = g.scratch[: m * (c1 - c0)].view(m, c1 - c0)
            torch.mm(w, g.flat[:, c0:c1], out=out)
            g.flat[:, c0:c1].copy_(out)

    def _check_bound(self) -> None:
        # Cheap guard (one tensor per agent per dtype): module.to() / assign-loading after the
        # mixer was built would silently detach the agents from the stacked storage.
        for g in self._groups.values():
            if not g.entries:
                continue
            e = g.entries[0]
            self._check_entry(g, e)

    def _check_entry(self, g: _Group, e: _Entry) -> None:
        ok, bad = True, 0
        if self._stacked:
            ok = e.tensors[0].data_ptr() == g.flat[:, e.offset :].data_ptr()
        else:
            for i, t in enumerate(e.tensors):
                if t.data_ptr() != g.flat[i, e.offset :].data_ptr():
                    ok, bad = False, i
                    break
        if not ok:
            raise RuntimeError(
                f"agent {bad} tensor {e.name!r} no longer lives in the mixer's stacked storage "
                "(was the module moved with .to(), or loaded with assign=True, after the mixer "
                "was built?). Fix: build the ConsensusMixer after moving/loading the agents, or "
                "call mixer.rebind()."
            )

    def verify(self) -> None:
        """Check that every agent tensor still views the stacked storage (raises otherwise)."""
        for g in self._groups.values():
            for e in g.entries:
                self._check_entry(g, e)

    @torch.no_grad()
    def rebind(self) -> None:
        """Re-attach agent tensors whose storage was replaced, copying their current values in."""
        m = self._num_agents
        for g in self._groups.values():
            for e in g.entries:
                sl = g.flat[:, e.offset : e.offset + e.numel]
                if self._stacked:
                    (leaf,) = e.tensors
                    if leaf.data_ptr() != sl.data_ptr():
                        sl.copy_(leaf.detach().reshape(m, -1))
                        leaf.data = sl.view(m, *e.shape)
                else:
                    for i, t in enumerate(e.tensors):
                        if t.data_ptr() != sl[i].data_ptr():
                            sl[i].copy_(t.detach().reshape(-1))
                            t.data = sl[i].view(e.shape)

    @torch.no_grad()
    def disagreement(self) -> float:
        """``||psi - mean_m psi_m||_2`` over all mixed tensors (0 when the agents agree)."""
        total = 0.0
        for g in self._groups.values():
            f = g.flat.double() if g.flat.dtype != torch.float64 else g.flat
            total += float(((f - f.mean(0, keepdim=True)) ** 2).sum())
        return total**0.5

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

"""Consensus across processes or machines with ``torch.distributed``: one agent per rank.

Each rank holds one agent. A mix all-gathers every rank's parameters (in chunks of
``chunk_numel`` elements) and applies the rank's own row of ``W = I - L``, in place in the
agent's own storage::

    psi_r <- sum_k (W ** steps)_rk psi_k

with the same :class:`~csar_torchrl.consensus.Topology`, the same buffer rules (floating-point
parameters and, with ``include_buffers``, floating-point buffers; integer buffers never) and the
same CTA / ATC orders (through :class:`~csar_torchrl.consensus.ConsensusHook`) as the
single-process :class:`~csar_torchrl.consensus.ConsensusMixer`, and the same results.

A training loop needs one call per iteration, on every rank::

    init_consensus_process_group()                 # torchrun env vars, or rank=, world_size=
    mixer = DistributedConsensusMixer(agent.net, Topology.ring(world_size))
    for step in range(T):
        loss.backward()
        mixer.mix()                                # CTA: between backward and step (the paper)
        optimizer.step()                           # (ATC: mix() after the step instead)

Starting the group (rendezvous, the store's bind address, timeouts, security) is
:mod:`csar_torchrl.consensus.process_group`; the pickle-free byte / JSON exchanges between ranks
are :mod:`csar_torchrl.consensus.collectives`. Nothing is unpickled from a peer: the mixer
exchanges tensors only.

Non-finite values (:mod:`csar_torchrl.consensus.finite`): before a mix every rank checks its own
agent and the ranks exchange one ``int64`` each (0, or 1 + the index of the first non-finite
tensor); if any rank holds NaN or inf, every rank raises
:class:`~csar_torchrl.consensus.NonFiniteAgentError` naming it, before anything is written, and
the group stays usable. Every chunk received from the peers is checked as well: a peer that
sends NaN or inf although it announced finite values raises
:class:`~csar_torchrl.consensus.ConsensusPeerError` naming it, and the chunk is not written.
"""

from __future__ import annotations

import datetime
import time

import torch
import torch.distributed as dist
from torch import nn

from .collectives import DEFAULT_MAX_MESSAGE_BYTES, all_gather_flat, all_gather_json
from .finite import NonFiniteAgentError, find_nonfinite, nonfinite_message
from .functional import mixing_matrix_power
from .layout import ParameterLayout, named_module_tensors
from .process_group import ConsensusPeerError
from .stale_copies import diverged_copies
from .topology import Topology
from .topology_schedule import TopologySchedule

__all__ = ["DistributedConsensusMixer"]


class DistributedConsensusMixer:
    """One agent per rank: ``mix()`` replaces this rank's parameters by its row of ``W psi``.

    The module's floating-point parameters (and buffers, with ``include_buffers``) are mixed in
    place, in their own storage, exactly as in
    :class:`~csar_torchrl.consensus.mixer.ConsensusMixer`: every alias (the
    optimizer's Parameters, a stock ``DQNLoss``'s BatchNorm buffers) reads the mixed values;
    gradients and optimizer state are untouched; integer buffers are never mixed. Every rank
    must build the mixer (it is a collective: it checks that all ranks hold the same
    architecture, topology and settings, exchanging JSON as tensors -- no pickle) and call
    :meth:`mix` equally often.

    Args:
        module (nn.Module): this rank's agent (its online network).
        topology (Topology or TopologySchedule): over all ``world_size`` ranks; agent index =
            rank in ``group``. Must be the same on every rank.

    Keyword Args:
        include_buffers (bool): also mix floating-point buffers. Default ``True``.
        steps (int): consensus iterations per mix (``W ** steps``). Default 1.
        group (ProcessGroup, optional): default the default group.
        timeout_s (float, optional): give the mixer its own group with this collective timeout
            (seconds); default: the group's timeout (``init_consensus_process_group``'s).
        chunk_numel (int): elements per all_gather (default 2**20): a mix is a few collectives
            over chunks, each rank keeps only an M x chunk receive buffer.
        check_finite (bool): refuse a mix while any rank holds NaN or inf, and check every
            chunk received from the peers (see the module docstring). Must be the same on
            every rank. Default ``True``.
        agent_names (sequence of str, optional): one name per rank (e.g. the robots), used in
            error messages.
        max_message_bytes (int): the longest set-up message (JSON) accepted from a peer
            (default :data:`~csar_torchrl.consensus.DEFAULT_MAX_MESSAGE_BYTES`).

    Raises:
        ConsensusPeerError: from :meth:`mix` when a peer died, hung past the timeout or cannot
            be reached, or sent a malformed message or non-finite parameters. The group is then
            unusable; restart the job (e.g. ``torchrun --max-restarts``) from the last
            checkpoints.
        NonFiniteAgentError: from :meth:`mix`, on every rank, when a rank's agent holds NaN or
            inf; nothing was written and the group is still usable (restore that rank's agent
            from its checkpoint, on every rank the same step, and go on).

    Examples:
        >>> # on every rank, after init_consensus_process_group():
        >>> # mixer = DistributedConsensusMixer(net, Topology.ring(dist.get_world_size()))
        >>> # loss.backward(); mixer.mix(); optimizer.step()          # CTA, the paper
    """

    def __init__(
        self,
        module: nn.Module,
        topology: Topology | TopologySchedule,
        *,
        include_buffers: bool = True,
        steps: int = 1,
        group=None,
        timeout_s: float | None = None,
        chunk_numel: int = 1 << 20,
        check_finite: bool = True,
        agent_names: list[str] | None = None,
        max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    ) -> None:
        if chunk_numel < 1:
            raise ValueError(f"chunk_numel must be >= 1, got {chunk_numel}.")
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}. Fix: steps=1.")
        if not dist.is_available() or not dist.is_initialized():
            raise ValueError(
                "torch.distributed is not initialised. Fix: call "
                "init_consensus_process_group() (or dist.init_process_group) on every rank "
                "before building the mixer."
            )
        if not isinstance(module, nn.Module):
            raise ValueError(
                f"expected this rank's nn.Module, got {type(module).__name__}. Fix: pass the one "
                "agent this process trains."
            )
        if timeout_s is not None:
            if timeout_s <= 0:
                raise ValueError(f"timeout_s must be > 0, got {timeout_s}.")
            group = dist.new_group(timeout=datetime.timedelta(seconds=timeout_s))
            self._own_group = True
        else:
            self._own_group = False
        self.group = group
        self.timeout_s = timeout_s
        self.module = module
        self.rank = dist.get_rank(group)
        self._num_agents = dist.get_world_size(group)
        self.steps = steps
        self.include_buffers = include_buffers
        self.num_mixes = 0
        self.chunk_numel = int(chunk_numel)
        self.check_finite = bool(check_finite)
        if agent_names is not None and len(agent_names) != self._num_agents:
            raise ValueError(f"agent_names must give {self._num_agents} names, one per rank, got "
                             f"{len(agent_names)}.")
        self.agent_names = None if agent_names is None else [str(n) for n in agent_names]
        self.max_message_bytes = int(max_message_bytes)
        named = self._named()
        self._layout = ParameterLayout(list(named), named, num_rows=1,
                                       block_numel=self.chunk_numel)
        self._check_same_on_all_ranks(topology)
        self.topology = topology
        self._scratch: dict = {}
        self._recv: dict = {}
        self._w_cache: dict = {}

    def _named(self) -> dict[str, torch.Tensor]:
        return named_module_tensors(self.module, include_buffers=self.include_buffers)

    def _check_same_on_all_ranks(self, topology) -> None:
        layout = self._layout.signature()
        topo = topology.adjacency.tolist() if isinstance(topology, Topology) else None
        mine = {"layout": layout, "topology": topo, "steps": self.steps,
                "include_buffers": self.include_buffers, "check_finite": self.check_finite}
        everyone = all_gather_json(mine, group=self.group, max_bytes=self.max_message_bytes)
        for r, theirs in enumerate(everyone):
            if not (isinstance(theirs, dict) and set(theirs) == set(mine)
                    and isinstance(theirs["layout"], list)
                    and all(isinstance(x, str) for x in theirs["layout"])):
                raise ConsensusPeerError(
                    f"rank {self.rank}: rank {r}'s set-up message is not the mixer's (expected "
                    f"an object with keys {sorted(mine)} and a list of strings as layout). Fix: "
                    "run the same csar_torchrl version on every rank.")
        for r, theirs in enumerate(everyone):
            if theirs["layout"] != everyone[0]["layout"]:
                diff = next(
                    (a, b) for a, b in zip(everyone[0]["layout"] + [None],
                                           theirs["layout"] + [None], strict=False) if a != b
                )
                raise ValueError(
                    f"rank {r} holds a different architecture from rank 0 (first difference: "
                    f"rank 0 {diff[0]} vs rank {r} {diff[1]}). Fix: every rank must build the "
                    "same network with the same config."
                )
            for key in ("topology", "steps", "include_buffers", "check_finite"):
                if theirs[key] != everyone[0][key]:
                    raise ValueError(
                        f"rank {r} uses a different {key} from rank 0. Fix: pass the same "
                        f"{key} on every rank, or mixing is not doubly stochastic."
                    )

    # ------------------------------------------------------------------ properties
    @property
    def num_agents(self) -> int:
        """M = the group's world size."""
        return self._num_agents

    @property
    def topology(self):
        """The topology or schedule (same on every rank)."""
        return self._topology

    @topology.setter
    def topology(self, topology) -> None:
        n = getattr(topology, "num_agents", None)
        if not isinstance(topology, (Topology, TopologySchedule)) and not callable(topology):
            raise ValueError(f"topology must be a Topology, got {type(topology).__name__}.")
        if n is not None and n != self._num_agents:
            raise ValueError(
                f"topology has {n} agents but the group has {self._num_agents} ranks. Fix: "
                f"Topology.ring({self._num_agents}) etc., one agent per rank."
            )
        self._topology = topology
        self._w_cache = {}

    # numel_per_agent / mixed_names repeat ConsensusMixer's on purpose (the `duplicates` pair
    # D15): the two mixers share one public surface so a loop can take either, and what they
    # share is ParameterLayout; these are one-line views of it. A common base class would drop
    # them from this class's API page (autodoc lists no inherited members here).
    @property
    def numel_per_agent(self) -> int:
        """Mixed scalars per agent."""
        return self._layout.numel

    @property
    def mixed_names(self) -> list[str]:
        """Names of the mixed tensors (``"param:..."`` / ``"buffer:..."``)."""
        return self._layout.names

    def verify(self, module: nn.Module | None = None) -> None:
        """Checks that ``module`` (e.g. this rank's loss) reads the mixed tensors; see
        :meth:`~csar_torchrl.consensus.mixer.ConsensusMixer.verify`."""
        if module is None:
            return
        problems = diverged_copies(self._named(), module)
        if problems:
            raise RuntimeError(
                f"rank {self.rank}: {type(module).__name__} does not read the mixed values -- "
                f"{problems[0]}. Fix: build the loss from this rank's network and do not "
                "replace the network's tensors afterwards.")

    def topology_at(self, step: int | None = None) -> Topology:
        """The topology of the next mix."""
        t = self._topology
        if isinstance(t, Topology):
            return t
        return t(self.num_mixes if step is None else step)

    # ------------------------------------------------------------------ the consensus step
    @torch.no_grad()
    def mix(self, topology: Topology | None = None, *, step: int | None = None) -> None:
        """All-gather the agents' parameters and apply this rank's row of ``W ** steps``.

        Raises:
            ConsensusPeerError: a peer died, hung past the timeout, or is unreachable, sent an
                invalid finiteness flag, or sent NaN / inf although it announced finite values
                (that chunk and the later ones are not written).
            NonFiniteAgentError: (``check_finite``) some rank's agent holds NaN or inf: raised
                on every rank, naming the rank(s) and tensor(s), before anything is written.
        """
        topo = topology if topology is not None else self.topology_at(step)
        if topo.num_agents != self._num_agents:
            raise ValueError(f"topology has {topo.num_agents} agents, group {self._num_agents}.")
        w_row = self._w_cache.get(topo)
        if w_row is None:
            w_row = mixing_matrix_power(topo, self.steps)[self.rank].view(1, -1)
            self._w_cache = {topo: w_row}
        m = self._num_agents
        if self.check_finite:
            self._refuse_nonfinite()

        # Chunked (pipelines better than one huge collective and needs only M x chunk of
        # memory): gather chunk c of every rank, then overwrite our own chunk c with
        # sum_k w_rk psi_k[c] -- later chunks are still untouched.
        def combine(g, x, y):
            recv = self._recv.get((g.dtype, g.device))
            need = m * self._layout.max_block()
            if recv is None or recv.numel() < need:
                recv = self._recv[(g.dtype, g.device)] = torch.empty(
                    need, dtype=g.dtype, device=g.device)
            gathered = recv[: m * x.shape[1]].view(m, x.shape[1])
            self._gather(gathered, x[0])
            if self.check_finite:
                self._check_received(gathered)
            torch.mm(w_row.to(device=g.device, dtype=g.dtype), gathered, out=y)

        self._layout.apply([self._named()], combine, self._scratch, what="rank")
        self.num_mixes += 1

    @torch.no_grad()
    def disagreement(self) -> float:
        """``||psi - mean_m psi_m||_2`` over all ranks (a collective; as
        :meth:`~csar_torchrl.consensus.mixer.ConsensusMixer.disagreement`)."""
        total = 0.0
        m = self._num_agents
        for t in self._named().values():
            if t.numel() == 0:
                continue
            f = t.detach().double().reshape(-1)
            mean = f.clone()
            self._reduce(mean)
            mean /= m
            sq = ((f - mean) ** 2).sum().reshape(1)
            self._reduce(sq)
            total += float(sq.item())
        return total ** 0.5

    def _refuse_nonfinite(self) -> None:
        # one int64 per rank: 0 = finite, 1 + i = tensor i is not; every rank then agrees
        names = self.mixed_names
        bad = find_nonfinite([self._named()], names)
        mine = torch.tensor([names.index(bad[0]) + 1 if bad else 0], dtype=torch.int64,
                            device=self._flag_device())
        flags = torch.empty(self._num_agents, dtype=torch.int64, device=mine.device)
        self._gather(flags, mine, what="consensus all_gather of the finiteness flags")
        culprits = {}
        for r, f in enumerate(flags.tolist()):
            if not 0 <= f <= len(names):
                raise ConsensusPeerError(
                    f"rank {self.rank}/{self._num_agents}: rank {r} sent finiteness flag {f} at "
                    f"mix {self.num_mixes}, not in [0, {len(names)}]. Fix: run the same "
                    "csar_torchrl version on every rank.")
            if f:
                culprits[r] = names[f - 1]
        if culprits:
            raise NonFiniteAgentError(
                nonfinite_message(culprits, who="rank", names=self.agent_names,
                                  where=f"mix {self.num_mixes} (on rank {self.rank})"),
                agents=culprits)

    def _flag_device(self) -> torch.device:
        if dist.get_backend(self.group) == "nccl":
            return torch.device("cuda", torch.cuda.current_device())
        return torch.device("cpu")

    def _check_received(self, gathered: torch.Tensor) -> None:
        sums = gathered.sum(1)  # one pass, no allocation; NaN / inf make a row's sum non-finite
        if bool(torch.isfinite(sums).all()):
            return
        rows = [r for r, ok in enumerate(torch.isfinite(gathered).all(1).tolist()) if not ok]
        if not rows:
            return  # a finite row whose sum overflowed
        raise ConsensusPeerError(
            f"rank {self.rank}/{self._num_agents}: rank(s) {rows} sent NaN or inf parameters "
            f"at mix {self.num_mixes} although they announced finite ones (a peer running "
            "without check_finite, or corrupted data). This chunk and the later ones were not "
            "written; chunks before it are mixed. Fix: run every rank with check_finite=True "
            "and restart the job from the last checkpoints.")

    def _reduce(self, t: torch.Tensor) -> None:
        try:
            dist.all_reduce(t, group=self.group)
        except Exception as e:  # noqa: BLE001 - DistBackendError, DistNetworkError, ...
            raise ConsensusPeerError(
                f"rank {self.rank}/{self._num_agents}: disagreement all_reduce failed: a peer "
                f"process died, hung or is unreachable. Cause: {type(e).__name__}: "
                f"{str(e).splitlines()[0] if str(e) else ''}") from e

    def _gather(self, out: torch.Tensor, mine: torch.Tensor, *,
                what: str = "consensus all_gather") -> None:
        t0 = time.monotonic()
        try:
            all_gather_flat(out.view(-1), mine, group=self.group)
        except Exception as e:  # noqa: BLE001 - DistBackendError, DistNetworkError, ...
            raise ConsensusPeerError(
                f"rank {self.rank}/{self._num_agents}: {what} failed after "
                f"{time.monotonic() - t0:.1f} s (timeout {self._timeout_text()}) at mix "
                f"{self.num_mixes}: a peer process died, hung or is unreachable. The process "
                "group is unusable now: stop this process and restart the job (torchrun "
                "--max-restarts resumes from the last checkpoints). Cause: "
                f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            ) from e

    def _timeout_text(self) -> str:
        return f"{self.timeout_s:g} s" if self.timeout_s is not None else "of the process group"

    def state_dict(self) -> dict:
        """The mix counter (parameters live in the agent's own state dict)."""
        return {"num_mixes": self.num_mixes}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restore the mix counter."""
        self.num_mixes = int(state_dict.get("num_mixes", 0))

    def close(self) -> None:
        """Destroy the mixer's own group (if ``timeout_s`` created one)."""
        if self._own_group and self.group is not None:
            try:
                dist.destroy_process_group(self.group)
            finally:
                self.group = None

    def __repr__(self) -> str:
        return (
            f"DistributedConsensusMixer(rank={self.rank}, num_agents={self._num_agents}, "
            f"numel_per_agent={self.numel_per_agent}, steps={self.steps}, "
            f"topology={self._topology!r})"
        )

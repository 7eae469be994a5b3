"""A time-varying communication graph: ``schedule(step) -> Topology``."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from .topology import Topology

__all__ = ["TopologySchedule"]


class TopologySchedule:
    """A time-varying topology: ``schedule(step) -> Topology``.

    Args:
        schedule: one of

            * a callable ``step -> Topology``;
            * a mapping ``{first_step: Topology}``: piecewise constant, the topology with the
              largest ``first_step <= step`` applies (must contain 0);
            * a sequence of topologies used cyclically (``seq[step % len(seq)]``), e.g.
              alternating matchings whose union is connected.

    The members of a schedule may be individually disconnected (build them with
    ``check_convergence=False``); consensus then needs the union over a window to be connected.

    Examples:
        >>> from csar_torchrl.consensus import Topology, TopologySchedule
        >>> sched = TopologySchedule({0: Topology.complete(4), 100: Topology.ring(4)})
        >>> sched(99) == Topology.complete(4), sched(100) == Topology.ring(4)
        (True, True)
        >>> pairs = [Topology.from_edges([(0, 1), (2, 3)], check_convergence=False),
        ...          Topology.from_edges([(1, 2), (3, 0)], check_convergence=False)]
        >>> TopologySchedule(pairs)(3).neighbors(1)
        [2]
    """

    def __init__(
        self,
        schedule: Callable[[int], Topology] | Mapping[int, Topology] | Sequence[Topology],
    ) -> None:
        if isinstance(schedule, Mapping):
            if 0 not in schedule:
                raise ValueError(
                    "a topology schedule mapping must contain step 0. Fix: add "
                    "{0: Topology.ring(M), ...}."
                )
            self._starts = sorted(int(k) for k in schedule)
            self._table = {int(k): v for k, v in schedule.items()}
            self._fn = self._lookup
            members = list(self._table.values())
        elif callable(schedule):
            self._fn = schedule
            members = []
        else:
            members = list(schedule)
            if not members:
                raise ValueError("empty topology sequence. Fix: pass at least one Topology.")
            self._fn = lambda step: members[step % len(members)]
        for t in members:
            if not isinstance(t, Topology):
                raise ValueError(
                    f"schedule member {t!r} is not a Topology. Fix: build it with Topology(...)."
                )
        sizes = {t.num_agents for t in members}
        if len(sizes) > 1:
            raise ValueError(
                f"schedule members have different numbers of agents {sorted(sizes)}. Fix: every "
                "topology in a schedule must span the same M agents."
            )
        self._num_agents = sizes.pop() if sizes else None

    def _lookup(self, step: int) -> Topology:
        start = 0
        for s in self._starts:
            if s <= step:
                start = s
            else:
                break
        return self._table[start]

    @property
    def num_agents(self) -> int | None:
        """M if known from the members (``None`` for a bare callable)."""
        return self._num_agents

    def __call__(self, step: int) -> Topology:
        topo = self._fn(int(step))
        if not isinstance(topo, Topology):
            raise ValueError(
                f"topology schedule returned {type(topo).__name__} at step {step}. Fix: the "
                "callable must return a Topology."
            )
        return topo

"""Communication graphs between the M agents and their consensus mixing matrices.

The consensus step of CSAR (Liu et al., ICRA 2023) moves every agent towards its neighbours::

    psi_m <- psi_m + sum_k a_mk (psi_k - psi_m)        i.e.   psi <- ((I - L) kron I) psi

with ``A = [a_mk]`` the weighted adjacency of an undirected graph, ``D = diag(A 1)`` the weighted
degrees and ``L = D - A`` the graph Laplacian. ``W = I - L`` is symmetric with rows summing to one
(doubly stochastic), so repeated mixing reaches the average of the agents iff the spectral radius
of ``W - 11^T / M`` (the *convergence factor*) is below one. That needs a connected graph and
weights that are not too large: a 4-ring with all weights 0.5 has the eigenvalue -1 and
oscillates forever. Metropolis-Hastings weights ``a_mk = 1 / (1 + max(d_m, d_k))`` are valid on
every connected graph and are the default of all factories here.

This module builds the graphs (:class:`Topology` and its factories); the maths on ``A`` (weight
rules, checks, ``L``, ``W``, components, stability) is :mod:`csar_torchrl.consensus.graph`, a
time-varying graph :class:`~csar_torchrl.consensus.topology_schedule.TopologySchedule`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch

from . import graph as _graph

__all__ = ["Topology"]


class Topology:
    """An undirected, weighted communication graph over M agents.

    Holds the weighted adjacency ``A`` (symmetric, non-negative, zero diagonal) and derives the
    degree, Laplacian ``L = D - A`` and consensus mixing matrix ``W = I - L`` from it.

    Args:
        adjacency (array-like): the M x M weighted adjacency matrix ``a_mk``.

    Keyword Args:
        check_convergence (bool, optional): if ``True`` (default) the graph must be connected and
            ``W`` must converge to the average (convergence factor < 1); a clear ``ValueError``
            says how to fix it otherwise. Set ``False`` for deliberately non-mixing graphs, e.g.
            :meth:`empty` for independent learners or the members of a time-varying
            :class:`~csar_torchrl.consensus.topology_schedule.TopologySchedule` whose union is
            connected.

    Raises:
        ValueError: if the matrix is not square, not symmetric, has negative, NaN or infinite
            weights, a non-zero diagonal, or (with ``check_convergence``) the graph is
            disconnected or ``W`` is unstable.

    Examples:
        >>> import torch
        >>> from csar_torchrl.consensus import Topology
        >>> topo = Topology.ring(4)                      # Metropolis weights: 1/3 on each edge
        >>> topo.mixing_matrix[0]
        tensor([0.3333, 0.3333, 0.0000, 0.3333], dtype=torch.float64)
        >>> round(topo.convergence_factor, 4)
        0.3333
        >>> Topology.from_edges([(0, 1), (1, 2)], num_agents=3).is_connected
        True
    """

    def __init__(self, adjacency, *, check_convergence: bool = True) -> None:
        a = _graph.as_matrix(adjacency)
        _graph.check_adjacency(a)
        self._adjacency = a
        if check_convergence:
            _graph.check_convergence(a)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_graph(
        cls,
        graph,
        *,
        weights: str = "metropolis",
        epsilon: float | None = None,
        check_convergence: bool = True,
    ) -> Topology:
        """Topology from an unweighted graph (M x M, non-zero = edge) and a weight rule.

        Args:
            graph (array-like): M x M; any non-zero off-diagonal entry is an edge.

        Keyword Args:
            weights (str): ``"metropolis"`` (``1 / (1 + max(d_m, d_k))``, default),
                ``"max_degree"`` (``1 / (1 + d_max)``) or ``"constant"`` (``epsilon``).
            epsilon (float, optional): edge weight for ``weights="constant"``.
            check_convergence (bool): see :class:`Topology`.

        Examples:
            >>> import torch
            >>> from csar_torchrl.consensus import Topology
            >>> Topology.from_graph(torch.ones(3, 3), weights="max_degree").adjacency[0, 1]
            tensor(0.3333, dtype=torch.float64)
        """
        g = _graph.as_matrix(graph)
        if not torch.allclose(g, g.T):
            raise ValueError(
                "graph is not symmetric. Fix: the consensus graph is undirected; pass "
                "(G + G.T) > 0."
            )
        return cls(_graph.weighted_adjacency(g, weights, epsilon),
                   check_convergence=check_convergence)

    @classmethod
    def from_edges(
        cls,
        edges: Iterable[Sequence],
        num_agents: int | None = None,
        *,
        weights: str | None = None,
        epsilon: float | None = None,
        check_convergence: bool = True,
    ) -> Topology:
        """Topology from an edge list.

        Args:
            edges: ``(m, k)`` pairs (weights from the rule) or ``(m, k, a_mk)`` triples (explicit
                weights). Each undirected edge once; ``(k, m)`` repeated with the same weight is
                accepted.
            num_agents (int, optional): M; defaults to ``1 + max index``.

        Keyword Args:
            weights (str, optional): weight rule for pairs (default ``"metropolis"``); must be
                ``None`` for triples.
            epsilon (float, optional): edge weight for ``weights="constant"``.
            check_convergence (bool): see :class:`Topology`.

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> topo = Topology.from_edges([(0, 1, 0.25), (1, 2, 0.25)])
            >>> topo.degree
            tensor([0.2500, 0.5000, 0.2500], dtype=torch.float64)
        """
        edges = [tuple(e) for e in edges]
        if any(len(e) not in (2, 3) for e in edges):
            raise ValueError(
                "each edge must be (m, k) or (m, k, weight). Fix: e.g. [(0, 1), (1, 2)]."
            )
        lens = {len(e) for e in edges}
        if len(lens) > 1:
            raise ValueError(
                "edge list mixes (m, k) pairs and (m, k, weight) triples. Fix: give a weight for "
                "every edge, or none and a weight rule."
            )
        idx = [int(x) for e in edges for x in e[:2]]
        if any(i < 0 for i in idx):
            raise ValueError("agent indices in edges must be >= 0.")
        m = num_agents if num_agents is not None else (max(idx) + 1 if idx else 1)
        if idx and max(idx) >= m:
            raise ValueError(
                f"edge index {max(idx)} out of range for num_agents={m}. Fix: agents are "
                f"numbered 0..M-1; pass num_agents >= {max(idx) + 1}."
            )
        a = torch.zeros(m, m, dtype=torch.float64)
        weighted = lens == {3}
        if weighted and weights is not None:
            raise ValueError(
                "edges carry explicit weights and a weight rule was given. Fix: pass either "
                "(m, k, weight) triples or (m, k) pairs with weights=..."
            )
        for e in edges:
            i, j = int(e[0]), int(e[1])
            if i == j:
                raise ValueError(
                    f"self-loop ({i}, {i}) in edges. Fix: remove it; the self-weight is implied "
                    "by W = I - L."
                )
            w = float(e[2]) if weighted else 1.0
            for p, q in ((i, j), (j, i)):
                if a[p, q] != 0 and a[p, q] != w:
                    raise ValueError(
                        f"edge ({i}, {j}) given twice with different weights. Fix: list each "
                        "undirected edge once."
                    )
                a[p, q] = w
        if weighted:
            return cls(a, check_convergence=check_convergence)
        return cls.from_graph(
            a, weights=weights or "metropolis", epsilon=epsilon, check_convergence=check_convergence
        )

    @classmethod
    def complete(cls, m: int, *, weights: str = "metropolis", epsilon: float | None = None):
        """Every agent talks to every other one (Metropolis: ``W = 11^T / M``, exact average).

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> Topology.complete(4).convergence_factor < 1e-12
            True
        """
        _check_m(m)
        return cls.from_graph(torch.ones(m, m), weights=weights, epsilon=epsilon)

    @classmethod
    def ring(cls, m: int, *, weights: str = "metropolis", epsilon: float | None = None):
        """Agent m talks to m-1 and m+1 (mod M). M <= 3 gives the complete graph.

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> Topology.ring(5).adjacency[0].tolist()
            [0.0, 0.3333333333333333, 0.0, 0.0, 0.3333333333333333]
        """
        _check_m(m)
        g = torch.zeros(m, m)
        for i in range(m):
            if m > 1:
                g[i, (i + 1) % m] = g[(i + 1) % m, i] = 1.0
        g.fill_diagonal_(0.0)
        return cls.from_graph(g, weights=weights, epsilon=epsilon)

    @classmethod
    def star(
        cls,
        m: int,
        center: int = 0,
        *,
        weights: str = "metropolis",
        epsilon: float | None = None,
        center_self_weight: float | None = None,
    ):
        """Agent ``center`` (e.g. the real robot) talks to everyone; the others only to it.

        Under Metropolis weights the centre keeps ``1 / M`` of itself, which shrinks as agents
        are added; ``center_self_weight`` fixes it instead, so that the number of agents and the
        centre's own weight can be studied apart.

        Keyword Args:
            weights (str): the weight rule (see :meth:`from_graph`); ignored when
                ``center_self_weight`` is given.
            epsilon (float, optional): edge weight for ``weights="constant"``.
            center_self_weight (float, optional): ``W[center, center]`` in ``(0, 1)``; every
                edge then weighs ``(1 - w) / (M - 1)`` and a leaf keeps ``1 - (1 - w) / (M - 1)``.

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> Topology.star(4, center=3).adjacency[3].tolist()
            [0.25, 0.25, 0.25, 0.0]
            >>> w = Topology.star(4, center=3, center_self_weight=0.4).mixing_matrix
            >>> round(float(w[3, 3]), 3), round(float(w[0, 3]), 3), round(float(w[0, 0]), 3)
            (0.4, 0.2, 0.8)
        """
        _check_m(m)
        if not 0 <= center < m:
            raise ValueError(f"center={center} out of range for m={m}. Fix: 0 <= center < m.")
        if center_self_weight is not None:
            w = float(center_self_weight)
            if not 0.0 < w < 1.0:  # also rejects nan
                raise ValueError(
                    f"center_self_weight must lie in (0, 1), got {center_self_weight!r}. Fix: "
                    "e.g. 0.25 (the Metropolis value for 4 agents), or None for Metropolis."
                )
            if m < 2:
                raise ValueError("center_self_weight needs m >= 2 agents (a star with leaves).")
            edge = (1.0 - w) / (m - 1)
            return cls.from_edges([(center, k, edge) for k in range(m) if k != center],
                                  num_agents=m)
        g = torch.zeros(m, m)
        g[center, :] = 1.0
        g[:, center] = 1.0
        return cls.from_graph(g, weights=weights, epsilon=epsilon)

    @classmethod
    def line(cls, m: int, *, weights: str = "metropolis", epsilon: float | None = None):
        """A path 0 - 1 - ... - (M-1).

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> Topology.line(3).degree.tolist()
            [0.3333333333333333, 0.6666666666666666, 0.3333333333333333]
        """
        _check_m(m)
        g = torch.zeros(m, m)
        for i in range(m - 1):
            g[i, i + 1] = g[i + 1, i] = 1.0
        return cls.from_graph(g, weights=weights, epsilon=epsilon)

    @classmethod
    def empty(cls, m: int) -> Topology:
        """No edges (``W = I``): independent learners, a baseline. Never converges for M > 1.

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> bool((Topology.empty(3).mixing_matrix == 1).diagonal().all())
            True
        """
        _check_m(m)
        return cls(torch.zeros(m, m), check_convergence=False)

    # ------------------------------------------------------------------ derived quantities
    @property
    def num_agents(self) -> int:
        """M, the number of agents."""
        return self._adjacency.shape[0]

    @property
    def adjacency(self) -> torch.Tensor:
        """Weighted adjacency ``A`` (float64, M x M, a copy)."""
        return self._adjacency.clone()

    @property
    def degree(self) -> torch.Tensor:
        """Weighted degrees ``d_m = sum_k a_mk`` (float64, M)."""
        return self._adjacency.sum(1)

    @property
    def laplacian(self) -> torch.Tensor:
        """Graph Laplacian ``L = D - A`` (float64, M x M)."""
        return _graph.laplacian(self._adjacency)

    @property
    def mixing_matrix(self) -> torch.Tensor:
        """Consensus mixing matrix ``W = I - L`` (float64, M x M, symmetric, rows sum to 1)."""
        return _graph.mixing_matrix(self._adjacency)

    @property
    def convergence_factor(self) -> float:
        """Spectral radius of ``W - 11^T / M``: the per-mix contraction of the disagreement.

        After k mixes with no gradient, ``||psi_k - mean|| <= rho^k ||psi_0 - mean||``.
        """
        return _graph.convergence_factor(self._adjacency)

    @property
    def is_connected(self) -> bool:
        """Whether every agent can reach every other one through edges of positive weight."""
        return len(self.components()) == 1

    def components(self) -> list[list[int]]:
        """Connected components, each a sorted list of agent indices."""
        return _graph.components(self._adjacency)

    def neighbors(self, m: int) -> list[int]:
        """Indices k with ``a_mk > 0``."""
        return torch.nonzero(self._adjacency[m] > 0).flatten().tolist()

    def remove_agents(self, agents: Iterable[int], *, weights: str = "metropolis") -> Topology:
        """The graph on the remaining agents (in order), re-weighted with ``weights``.

        Useful when an agent drops out: the survivors rebuild Metropolis weights.
        """
        drop = set(int(a) for a in agents)
        keep = [i for i in range(self.num_agents) if i not in drop]
        if not keep:
            raise ValueError("cannot remove every agent. Fix: keep at least one.")
        g = self._adjacency[keep][:, keep] > 0
        return Topology.from_graph(g, weights=weights)

    def __eq__(self, other) -> bool:
        return isinstance(other, Topology) and torch.equal(self._adjacency, other._adjacency)

    def __hash__(self) -> int:
        return hash(tuple(self._adjacency.flatten().tolist()))

    def __repr__(self) -> str:
        return (
            f"Topology(num_agents={self.num_agents}, edges={int((self._adjacency > 0).sum()) // 2}"
            f", convergence_factor={self.convergence_factor:.4f})"
        )


def _check_m(m: int) -> None:
    if not isinstance(m, int) or m < 1:
        raise ValueError(f"number of agents must be an int >= 1, got {m!r}.")

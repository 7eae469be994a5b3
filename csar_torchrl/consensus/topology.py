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
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import torch

__all__ = ["Topology", "TopologySchedule", "WEIGHT_RULES"]

WEIGHT_RULES = ("metropolis", "max_degree", "constant")

_STABILITY_TOL = 1e-9


def _as_matrix(adjacency) -> torch.Tensor:
    a = torch.as_tensor(adjacency, dtype=torch.float64).detach().clone().cpu()
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(
            f"adjacency must be a square M x M matrix, got shape {tuple(a.shape)}. "
            "Fix: pass one row and one column per agent, e.g. Topology(torch.ones(4, 4) - "
            "torch.eye(4)) or use a factory such as Topology.ring(4)."
        )
    if a.shape[0] < 1:
        raise ValueError("adjacency is empty. Fix: pass at least one agent (a 1 x 1 zero matrix).")
    return a


def _apply_rule(graph: torch.Tensor, weights: str, epsilon: float | None) -> torch.Tensor:
    """Weighted adjacency from a 0/1 graph according to a weight rule."""
    graph = (graph > 0).to(torch.float64)
    graph.fill_diagonal_(0.0)
    deg = graph.sum(1)
    if weights == "metropolis":
        # a_mk = 1 / (1 + max(d_m, d_k)) on every edge.
        w = 1.0 / (1.0 + torch.maximum(deg[:, None], deg[None, :]))
    elif weights == "max_degree":
        # a_mk = 1 / (1 + d_max) on every edge.
        w = torch.full_like(graph, 1.0 / (1.0 + float(deg.max()) if deg.numel() else 1.0))
    elif weights == "constant":
        if epsilon is None:
            raise ValueError(
                "weights='constant' needs epsilon (the weight of every edge). Fix: pass "
                "epsilon=0.2, say, with epsilon < 1 / max_degree, or use weights='metropolis'."
            )
        if not (float(epsilon) > 0):
            raise ValueError(
                f"epsilon must be > 0, got {epsilon}. Fix: pass a small positive edge weight "
                "(epsilon < 1 / max_degree is always safe)."
            )
        w = torch.full_like(graph, float(epsilon))
    else:
        raise ValueError(
            f"unknown weight rule {weights!r}. Fix: use one of {WEIGHT_RULES} "
            "('metropolis' is valid on every connected graph)."
        )
    return graph * w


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
            :class:`TopologySchedule` whose union is connected.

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
        a = _as_matrix(adjacency)
        if not torch.isfinite(a).all():
            bad = torch.nonzero(~torch.isfinite(a))[0].tolist()
            raise ValueError(
                f"adjacency has a NaN or infinite weight at {tuple(bad)}. Fix: every a_mk must "
                "be a finite number >= 0 (0 = no edge)."
            )
        if (a < 0).any():
            bad = torch.nonzero(a < 0)[0].tolist()
            raise ValueError(
                f"adjacency has a negative weight {a[bad[0], bad[1]].item():g} at {tuple(bad)}. "
                "Fix: weights must be >= 0; use 0 for 'no edge' or Metropolis weights "
                "(Topology.from_graph(graph, weights='metropolis'))."
            )
        diag = torch.diagonal(a)
        if (diag != 0).any():
            i = int(torch.nonzero(diag)[0])
            raise ValueError(
                f"adjacency has a non-zero diagonal (a_{i}{i} = {diag[i].item():g}). Fix: set the "
                "diagonal to 0; an agent's self-weight is implied by W = I - L."
            )
        if not torch.allclose(a, a.T, rtol=0.0, atol=1e-12):
            i, j = torch.nonzero((a - a.T).abs() > 1e-12)[0].tolist()
            raise ValueError(
                f"adjacency is not symmetric: a_{i}{j} = {a[i, j].item():g} but a_{j}{i} = "
                f"{a[j, i].item():g}. Fix: the consensus graph is undirected; use (A + A.T) / 2 or "
                "give each edge once in Topology.from_edges."
            )
        self._adjacency = a
        if check_convergence:
            if not self.is_connected:
                comps = self.components()
                raise ValueError(
                    f"graph is disconnected: {len(comps)} components {comps}, so the agents can "
                    "never agree on one average. Fix: add edges joining the components (e.g. "
                    "Topology.ring(M) or Topology.line(M)), or pass check_convergence=False for "
                    "deliberately separate groups."
                )
            rho = self.convergence_factor
            if rho >= 1.0 - _STABILITY_TOL:
                eig = torch.linalg.eigvalsh(self.mixing_matrix)
                raise ValueError(
                    f"mixing matrix W = I - L is unstable: convergence factor rho(W - 11^T/M) = "
                    f"{rho:.4f} >= 1 (eigenvalues of W: {[round(x, 4) for x in eig.tolist()]}), "
                    "so repeated mixing never reaches the average (an eigenvalue <= -1 makes the "
                    "agents oscillate or diverge). Fix: use Metropolis-Hastings weights "
                    "a_mk = 1 / (1 + max(d_m, d_k)), i.e. "
                    "Topology.from_graph(adjacency > 0, weights='metropolis'), or scale the "
                    "weights down so every weighted degree is < 1."
                )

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
        g = _as_matrix(graph)
        if not torch.allclose(g, g.T):
            raise ValueError(
                "graph is not symmetric. Fix: the consensus graph is undirected; pass "
                "(G + G.T) > 0."
            )
        return cls(_apply_rule(g, weights, epsilon), check_convergence=check_convergence)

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
        cls, m: int, center: int = 0, *, weights: str = "metropolis", epsilon: float | None = None
    ):
        """Agent ``center`` (e.g. the real robot) talks to everyone; the others only to it.

        Examples:
            >>> from csar_torchrl.consensus import Topology
            >>> Topology.star(4, center=3).adjacency[3].tolist()
            [0.25, 0.25, 0.25, 0.0]
        """
        _check_m(m)
        if not 0 <= center < m:
            raise ValueError(f"center={center} out of range for m={m}. Fix: 0 <= center < m.")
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
        return torch.diag(self.degree) - self._adjacency

    @property
    def mixing_matrix(self) -> torch.Tensor:
        """Consensus mixing matrix ``W = I - L`` (float64, M x M, symmetric, rows sum to 1)."""
        return torch.eye(self.num_agents, dtype=torch.float64) - self.laplacian

    @property
    def convergence_factor(self) -> float:
        """Spectral radius of ``W - 11^T / M``: the per-mix contraction of the disagreement.

        After k mixes with no gradient, ``||psi_k - mean|| <= rho^k ||psi_0 - mean||``.
        """
        m = self.num_agents
        w = self.mixing_matrix - torch.full((m, m), 1.0 / m, dtype=torch.float64)
        return float(torch.linalg.eigvalsh(w).abs().max())

    @property
    def is_connected(self) -> bool:
        """Whether every agent can reach every other one through edges of positive weight."""
        return len(self.components()) == 1

    def components(self) -> list[list[int]]:
        """Connected components, each a sorted list of agent indices."""
        m = self.num_agents
        seen = [False] * m
        comps = []
        nbrs = [torch.nonzero(self._adjacency[i] > 0).flatten().tolist() for i in range(m)]
        for s in range(m):
            if seen[s]:
                continue
            stack, comp = [s], []
            seen[s] = True
            while stack:
                v = stack.pop()
                comp.append(v)
                for u in nbrs[v]:
                    if not seen[u]:
                        seen[u] = True
                        stack.append(u)
            comps.append(sorted(comp))
        return comps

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

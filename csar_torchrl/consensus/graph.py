"""Maths on a weighted adjacency matrix ``A``: weight rules, checks, ``L``, ``W``, stability.

Plain functions of an M x M float64 tensor, used by :class:`~csar_torchrl.consensus.Topology`
(which builds the graphs): the weight rules that turn a 0/1 graph into ``A``, the checks a
valid ``A`` passes, the Laplacian ``L = D - A``, the mixing matrix ``W = I - L``, the connected
components and the convergence factor ``rho(W - 11^T / M)`` with the stability check on it.
"""

from __future__ import annotations

import torch

__all__ = [
    "WEIGHT_RULES",
    "as_matrix",
    "check_adjacency",
    "check_convergence",
    "components",
    "convergence_factor",
    "laplacian",
    "mixing_matrix",
    "weighted_adjacency",
]

WEIGHT_RULES = ("metropolis", "max_degree", "constant")

_STABILITY_TOL = 1e-9


def as_matrix(adjacency) -> torch.Tensor:
    """A float64 CPU copy of ``adjacency``; raises unless it is a non-empty square matrix.

    Examples:
        >>> as_matrix([[0, 1], [1, 0]]).dtype
        torch.float64
    """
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


def weighted_adjacency(graph: torch.Tensor, weights: str, epsilon: float | None) -> torch.Tensor:
    """Weighted adjacency from a 0/1 graph according to a weight rule of :data:`WEIGHT_RULES`.

    ``"metropolis"``: ``a_mk = 1 / (1 + max(d_m, d_k))``; ``"max_degree"``: ``1 / (1 + d_max)``;
    ``"constant"``: ``epsilon`` on every edge.

    Examples:
        >>> weighted_adjacency(torch.ones(2, 2), "metropolis", None).tolist()
        [[0.0, 0.5], [0.5, 0.0]]
    """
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


def check_adjacency(a: torch.Tensor) -> None:
    """Raises unless ``a`` is finite, non-negative, symmetric and has a zero diagonal.

    Examples:
        >>> check_adjacency(torch.tensor([[0.0, 0.5], [0.5, 0.0]]))   # valid: no error
    """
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


def laplacian(a: torch.Tensor) -> torch.Tensor:
    """Graph Laplacian ``L = D - A``, ``D = diag(A 1)``.

    Examples:
        >>> laplacian(torch.tensor([[0.0, 0.5], [0.5, 0.0]])).tolist()
        [[0.5, -0.5], [-0.5, 0.5]]
    """
    return torch.diag(a.sum(1)) - a


def mixing_matrix(a: torch.Tensor) -> torch.Tensor:
    """Consensus mixing matrix ``W = I - L`` (float64; symmetric, rows sum to 1).

    Examples:
        >>> mixing_matrix(torch.tensor([[0.0, 0.5], [0.5, 0.0]], dtype=torch.float64)).tolist()
        [[0.5, 0.5], [0.5, 0.5]]
    """
    return torch.eye(a.shape[0], dtype=torch.float64) - laplacian(a)


def convergence_factor(a: torch.Tensor) -> float:
    """Spectral radius of ``W - 11^T / M``: the per-mix contraction of the disagreement.

    Examples:
        >>> convergence_factor(torch.tensor([[0.0, 0.5], [0.5, 0.0]], dtype=torch.float64))
        0.0
    """
    m = a.shape[0]
    w = mixing_matrix(a) - torch.full((m, m), 1.0 / m, dtype=torch.float64)
    return float(torch.linalg.eigvalsh(w).abs().max())


def components(a: torch.Tensor) -> list[list[int]]:
    """Connected components over the edges of positive weight, each a sorted list of indices.

    Examples:
        >>> components(torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
        [[0, 1], [2]]
    """
    m = a.shape[0]
    seen = [False] * m
    comps = []
    nbrs = [torch.nonzero(a[i] > 0).flatten().tolist() for i in range(m)]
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


def check_convergence(a: torch.Tensor) -> None:
    """Raises unless the graph is connected and ``W`` converges to the average (``rho < 1``).

    Examples:
        >>> check_convergence(torch.tensor([[0.0, 0.5], [0.5, 0.0]], dtype=torch.float64))
    """
    comps = components(a)
    if len(comps) != 1:
        raise ValueError(
            f"graph is disconnected: {len(comps)} components {comps}, so the agents can "
            "never agree on one average. Fix: add edges joining the components (e.g. "
            "Topology.ring(M) or Topology.line(M)), or pass check_convergence=False for "
            "deliberately separate groups."
        )
    rho = convergence_factor(a)
    if rho >= 1.0 - _STABILITY_TOL:
        eig = torch.linalg.eigvalsh(mixing_matrix(a))
        raise ValueError(
            f"mixing matrix W = I - L is unstable: convergence factor rho(W - 11^T/M) = "
            f"{rho:.4f} >= 1 (eigenvalues of W: {[round(x, 4) for x in eig.tolist()]}), "
            "so repeated mixing never reaches the average (an eigenvalue <= -1 makes the "
            "agents oscillate or diverge). Fix: use Metropolis-Hastings weights "
            "a_mk = 1 / (1 + max(d_m, d_k)), i.e. "
            "Topology.from_graph(adjacency > 0, weights='metropolis'), or scale the "
            "weights down so every weighted degree is < 1."
        )

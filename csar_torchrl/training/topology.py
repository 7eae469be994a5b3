"""The consensus graph of a run, by name (``consensus.topology`` of the recipes)."""

from __future__ import annotations

__all__ = ["TOPOLOGIES", "make_topology"]

TOPOLOGIES = ("star", "complete", "ring", "line", "empty")


def make_topology(
    kind: str,
    m: int,
    *,
    real_index: int | None = None,
    weights: str = "metropolis",
    center_self_weight: float | None = None,
):
    """The consensus graph over ``m`` agents.

    ``"star"`` (default of the recipes) puts the real robot at the centre: it is connected with
    every sim agent, sim agents only with it (the paper's figure). ``"complete"``, ``"ring"``,
    ``"line"`` and ``"empty"`` (no mixing, independent learners) are the ablation's graphs.
    Edge weights: Metropolis-Hastings (``a_mk = 1 / (1 + max(d_m, d_k))``), valid on any
    connected graph. ``center_self_weight`` (star only) fixes the real robot's own weight in
    ``W`` instead of Metropolis' ``1 / m`` (the self-weight study of docs/results.md).
    """
    from csar_torchrl.consensus import Topology

    real_index = m - 1 if real_index is None else real_index
    if center_self_weight is not None and kind != "star":
        raise ValueError(
            f"center_self_weight is the star centre's weight; topology {kind!r} has no centre. "
            "Fix: set consensus.center_self_weight=null, or consensus.topology=star."
        )
    if kind == "star":
        return Topology.star(m, center=real_index, weights=weights,
                             center_self_weight=center_self_weight)
    if kind == "complete":
        return Topology.complete(m, weights=weights)
    if kind == "ring":
        return Topology.ring(m, weights=weights)
    if kind == "line":
        return Topology.line(m, weights=weights)
    if kind == "empty":
        return Topology.empty(m)
    raise ValueError(f"topology must be one of {TOPOLOGIES}, got {kind!r}.")

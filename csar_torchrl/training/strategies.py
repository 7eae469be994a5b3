"""The paper's training strategies (section IV): their robots, consensus graph and start.

=================  ===========================================================================
strategy           robots (env -> agent)                              consensus
=================  ===========================================================================
``sim_only``       ``sim0`` -> agent 0 (pre-training until a success level)   none
``sim_and_real``   ``sim0..sim{N-1}`` -> agents 0..N-1, ``real`` -> agent N  ``ConsensusMixer``
                   (CSAR; every agent starts from the pre-trained model)
``sim_to_real``    ``real`` -> agent 0 (fine-tune the pre-trained model alone)  none, never mixes
``shared_replay``  ``sim0..sim{N-1}`` and ``real`` -> agent 0: one net, sim     none
                   and real transitions in one replay (Di-Castro Shashua et
                   al., NeurIPS 2021)
=================  ===========================================================================

Pre-trained models are saved once per pre-training configuration in a cache folder and reused by
every run and ablation (:mod:`csar_torchrl.experiments.pretrain`); :func:`load_pretrained` loads
one into an agent.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from csar_torchrl.consensus import Topology

__all__ = [
    "STRATEGIES",
    "RobotLayout",
    "load_pretrained",
    "make_topology",
    "robot_layout",
]

STRATEGIES = ("sim_only", "sim_and_real", "sim_to_real", "shared_replay")
TOPOLOGIES = ("star", "complete", "ring", "line", "empty")


@dataclass(frozen=True)
class RobotLayout:
    """Which robots a strategy runs and which agent drives each.

    Attributes:
        names: robot names, sim robots first, ``"real"`` last.
        agent_of_env: agent index of each robot.
        num_agents: number of distinct agents (nets).
        main: the robot whose success the strategy is judged on (``"sim0"`` for ``sim_only``,
            ``"real"`` otherwise).
        mixes: whether the strategy runs consensus.
    """

    names: tuple[str, ...]
    agent_of_env: tuple[int, ...]
    num_agents: int
    main: str
    mixes: bool

    def role(self, name: str) -> str:
        return "real" if name == "real" else "sim"


def robot_layout(strategy: str, num_sim: int) -> RobotLayout:
    """The robots of ``strategy`` with ``num_sim`` simulated UR5s.

    Examples:
        >>> robot_layout("sim_and_real", 2).names
        ('sim0', 'sim1', 'real')
        >>> robot_layout("shared_replay", 1).agent_of_env
        (0, 0)
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}.")
    if strategy in ("sim_and_real", "shared_replay") and num_sim < 1:
        raise ValueError(f"strategy {strategy!r} needs num_sim >= 1, got {num_sim}.")
    sims = tuple(f"sim{i}" for i in range(num_sim))
    if strategy == "sim_only":
        return RobotLayout(("sim0",), (0,), 1, "sim0", False)
    if strategy == "sim_to_real":
        return RobotLayout(("real",), (0,), 1, "real", False)
    if strategy == "shared_replay":
        return RobotLayout((*sims, "real"), (0,) * (num_sim + 1), 1, "real", False)
    return RobotLayout((*sims, "real"), tuple(range(num_sim + 1)), num_sim + 1, "real", True)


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


def load_pretrained(agent: Any, state: Mapping[str, Any]) -> None:
    """Loads a pre-trained agent state's online and target networks into ``agent``.

    Only the networks are taken (optimizer state, epsilon and counters start fresh: the
    fine-tuning phase is a new training run); the copy is in place, so a ``ConsensusMixer`` built
    before or after still sees the agent's tensors.
    """
    _load_grown(agent.net, state["net"])
    _load_grown(agent.loss_module, state["loss"])
    averaged = getattr(agent, "averaged_net", None)
    if averaged is not None:  # until its first update the average must be the start, not the
        _load_grown(averaged.module, state["net"])  # initial weights (its first update copies)


def _load_grown(module: Any, state: Mapping[str, Any]) -> None:
    """``module.load_state_dict(state)``, where ``module`` may also hold a
    :class:`~csar_torchrl.modules.SuctionNet` refinement the start lacks (a start pre-trained
    with ``refine_width=0``): those parameters keep their initial values, whose residual is
    zero, so the loaded net computes the start's Q map. Any other difference is an error."""
    missing, unexpected = module.load_state_dict(state, strict=False)
    grown = [k for k in missing if ".refine." in f".{k}"]
    if unexpected or len(grown) != len(missing):
        others = [k for k in missing if k not in grown]
        raise RuntimeError(
            f"the pre-trained state does not fit this agent's network: missing "
            f"{others[:3]}, unexpected {list(unexpected)[:3]}; pre-train with the same net "
            "config (only a SuctionNet refinement may be added after pre-training).")

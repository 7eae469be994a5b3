"""The paper's training strategies (section IV): which robots each runs, which agent drives each.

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

The consensus graph of a run is :func:`csar_torchrl.training.topology.make_topology`; the
pre-trained start, :mod:`csar_torchrl.training.pretrained`.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["REAL_ROBOT", "STRATEGIES", "RobotLayout", "is_real", "robot_layout"]

STRATEGIES = ("sim_only", "sim_and_real", "sim_to_real", "shared_replay")
#: the name of the real robot in every layout (the simulated ones are ``sim0``, ``sim1``, ...)
REAL_ROBOT = "real"


def is_real(name: str) -> bool:
    """True for the real robot's name, False for a simulated robot's.

    Examples:
        >>> is_real("real"), is_real("sim0")
        (True, False)
    """
    return name == REAL_ROBOT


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
        return RobotLayout((REAL_ROBOT,), (0,), 1, REAL_ROBOT, False)
    if strategy == "shared_replay":
        return RobotLayout((*sims, REAL_ROBOT), (0,) * (num_sim + 1), 1, REAL_ROBOT, False)
    return RobotLayout((*sims, REAL_ROBOT), tuple(range(num_sim + 1)), num_sim + 1, REAL_ROBOT,
                       True)

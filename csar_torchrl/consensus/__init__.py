"""Consensus over M agents' parameters: topologies, the Laplacian mixing step, hooks.

Imports only torch, tensordict and torchrl; knows nothing of envs, modules or training.
"""

from .distributed import (
    DEFAULT_TIMEOUT_S,
    ConsensusPeerError,
    DistributedConsensusMixer,
    init_consensus_process_group,
)
from .hooks import ConsensusHook
from .mixer import ConsensusMixer, consensus_step, mixing_matrix_power
from .topology import WEIGHT_RULES, Topology, TopologySchedule

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "ConsensusHook",
    "ConsensusPeerError",
    "DistributedConsensusMixer",
    "init_consensus_process_group",
    "ConsensusMixer",
    "Topology",
    "TopologySchedule",
    "WEIGHT_RULES",
    "consensus_step",
    "mixing_matrix_power",
]

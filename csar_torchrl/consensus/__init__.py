"""Consensus over M agents' parameters: topologies, the Laplacian mixing step, hooks.

Imports only torch, tensordict and torchrl; knows nothing of envs, modules or training.
"""

from .collectives import (
    DEFAULT_MAX_MESSAGE_BYTES,
    all_gather_bytes,
    all_gather_json,
    broadcast_bytes,
    broadcast_json,
)
from .distributed import DistributedConsensusMixer
from .finite import NonFiniteAgentError
from .functional import consensus_step, mixing_matrix_power
from .graph import WEIGHT_RULES
from .hooks import CONSENSUS_ORDERS, ConsensusHook
from .mixer import ConsensusMixer
from .process_group import (
    DEFAULT_TIMEOUT_S,
    ConsensusPeerError,
    init_consensus_process_group,
    listening_addresses,
)
from .schedule import MixSchedule
from .topology import Topology
from .topology_schedule import TopologySchedule

__all__ = [
    "CONSENSUS_ORDERS",
    "DEFAULT_MAX_MESSAGE_BYTES",
    "DEFAULT_TIMEOUT_S",
    "ConsensusHook",
    "ConsensusPeerError",
    "DistributedConsensusMixer",
    "NonFiniteAgentError",
    "init_consensus_process_group",
    "all_gather_bytes",
    "all_gather_json",
    "broadcast_bytes",
    "broadcast_json",
    "listening_addresses",
    "ConsensusMixer",
    "MixSchedule",
    "Topology",
    "TopologySchedule",
    "WEIGHT_RULES",
    "consensus_step",
    "mixing_matrix_power",
]

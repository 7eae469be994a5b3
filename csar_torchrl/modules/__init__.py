"""Suction Q-network and pixel-wise Q-value actors."""

from csar_torchrl.modules.actor import (
    QMapFlatten,
    make_exploration_module,
    make_policies,
    make_q_actor,
)
from csar_torchrl.modules.exploration import PixelEGreedyModule
from csar_torchrl.modules.heuristic import (
    DepthHeuristicPolicy,
    flat_top_centre,
    flat_top_distance,
    flat_top_scores,
)
from csar_torchrl.modules.precision import (
    PRECISIONS,
    InferenceCopy,
    bf16_support,
    compute_dtype,
    resolve_precision,
)
from csar_torchrl.modules.qmap_filter import QMAP_FILTER_MODES, QMapFilter, SealFilter
from csar_torchrl.modules.suction_net import SuctionNet, min_heightmap_size
from csar_torchrl.modules.symmetrize import D4Average

__all__ = [
    "SuctionNet",
    "min_heightmap_size",
    "D4Average",
    "QMapFilter",
    "QMAP_FILTER_MODES",
    "SealFilter",
    "DepthHeuristicPolicy",
    "flat_top_centre",
    "flat_top_distance",
    "flat_top_scores",
    "QMapFlatten",
    "make_q_actor",
    "make_exploration_module",
    "PixelEGreedyModule",
    "make_policies",
    "PRECISIONS",
    "InferenceCopy",
    "bf16_support",
    "compute_dtype",
    "resolve_precision",
]

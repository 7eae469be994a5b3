"""The ``net`` config section's schema: :class:`NetConfig`, keyword arguments of
:class:`~csar_torchrl.modules.SuctionNet`.

The section names the net with ``_target_``; SuctionNet's signature says which keys exist and
gives the defaults (the fields here default to :data:`~csar_torchrl.schema.REQUIRED`); the
fields' ``metadata`` (:mod:`csar_torchrl.schema`) hold the ranges and choices the recipe
validator checks. Whether a heightmap is big enough for the net's trunks is
:func:`~csar_torchrl.modules.min_heightmap_size`.

Examples:
    >>> from dataclasses import fields
    >>> [f.metadata["choices"] for f in fields(NetConfig) if f.name == "lite_stride"]
    [(1, 2, 4, 8)]
"""

from __future__ import annotations

from dataclasses import dataclass

from csar_torchrl.schema import MAX_HEIGHTMAP_SIZE, REQUIRED, option

__all__ = ["MAX_NET_WIDTH", "MAX_ZOOM", "NetConfig"]

#: channel widths of the lite trunks / the refinement: parameters grow with the square
MAX_NET_WIDTH = 256
#: input zoom of the net: activations grow with its square (the paper zooms 2x)
MAX_ZOOM = 4.0


@dataclass
class NetConfig:
    """``net``: :class:`~csar_torchrl.modules.SuctionNet`'s keyword arguments."""

    variant: str = option(REQUIRED, choices=("paper", "lite"))
    heightmap_size: int = option(REQUIRED, range=(8, MAX_HEIGHTMAP_SIZE),
                                 doc="pixels; SuctionNet needs >= 8, and more for a coarse trunk")
    zoom: float | None = option(REQUIRED, range=(0, MAX_ZOOM), lo_open=True,
                                doc="input zoom (null: the variant's)")
    lite_width: int = option(REQUIRED, range=(1, MAX_NET_WIDTH))
    lite_stride: int = option(REQUIRED, choices=(1, 2, 4, 8),
                              doc="output stride of the lite trunks")
    refine_width: int = option(REQUIRED, range=(0, MAX_NET_WIDTH))
    trunk_weights: str | None = option(REQUIRED)
    depth_mean: float = option(REQUIRED, doc="metres")
    depth_std: float = option(REQUIRED, range=(0, None), lo_open=True, doc="metres")
    channels_last: bool = option(REQUIRED)

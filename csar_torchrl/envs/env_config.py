"""The env config sections' schemas: ``env.sim`` (:class:`SimEnvConfig`) and ``env.real``
(:class:`RealEnvConfig`), keyword arguments of :class:`~csar_torchrl.envs.SimUR5Env` and
:class:`~csar_torchrl.envs.real.RealUR5Env`.

A section names its env with ``_target_`` and passes its keys as keyword arguments: the env's
signature says which keys exist and gives the defaults (the fields here default to
:data:`~csar_torchrl.schema.REQUIRED`, the env's own default applies to a key the yaml omits);
these dataclasses hold the types, ranges and choices of the keys a user types (field
``metadata``, :mod:`csar_torchrl.schema`), which the recipe validator reads. The real env's
option groups (``pick``, ``motion``, ``reset``, ``recovery``) are its option dataclasses, whose
fields carry their own metadata.

Examples:
    >>> from dataclasses import fields
    >>> {f.name: f.metadata["range"] for f in fields(SimEnvConfig) if f.name == "num_objects"}
    {'num_objects': (1, 100)}
"""

from __future__ import annotations

from dataclasses import dataclass

from csar_torchrl.envs.real.cell.backend_options import (
    MotionOptions,
    PickOptions,
    RecoveryOptions,
    ResetOptions,
)
from csar_torchrl.schema import (
    MAX_HEIGHTMAP_SIZE,
    REQUIRED,
    option,
    seed_option,
    steps_option,
)

__all__ = ["MAX_CAMERA_SIDE", "MAX_OBJECTS", "EnvConfig", "RealEnvConfig", "SimEnvConfig"]

#: objects in a scene: a 0.448 m workspace holds ~80 cubes of 5 cm in one layer
MAX_OBJECTS = 100
#: camera pixels per side of the simulated camera: 4K (the paper's Kinect: 1280x720)
MAX_CAMERA_SIDE = 4096
_POSITIVE = {"range": (0, None), "lo_open": True}


@dataclass
class EnvConfig:
    """The keys SimUR5Env and RealUR5Env share."""

    heightmap_size: int = option(REQUIRED, range=(8, MAX_HEIGHTMAP_SIZE),
                                 doc="pixels; SuctionNet needs >= 8, and more for a coarse trunk")
    heightmap_resolution: float = option(REQUIRED, **_POSITIVE, doc="metres per pixel")
    workspace_size: float = option(REQUIRED, **_POSITIVE, doc="metres")
    table_height: float = option(REQUIRED, doc="metres")
    num_objects: int = option(REQUIRED, range=(1, MAX_OBJECTS))
    object_size: float = option(REQUIRED, **_POSITIVE, doc="metres")
    porous_fraction: float = option(REQUIRED, range=(0, 1), hi_open=True,
                                    doc="share of porous objects (never seal)")
    object_set: str = option(REQUIRED, kind="object_set")
    max_steps: int | None = steps_option(REQUIRED, doc="steps per episode")
    max_consecutive_failures: int | None = steps_option(REQUIRED)
    empty_threshold: int = option(REQUIRED, range=(0, MAX_OBJECTS),
                                  doc="objects left when a scene counts as empty")
    action_mask: bool = option(REQUIRED)
    seed: int = seed_option(REQUIRED)
    device: str | None = option(REQUIRED)
    run_type_checks: bool = option(REQUIRED)
    allow_done_after_reset: bool = option(REQUIRED)


@dataclass
class SimEnvConfig(EnvConfig):
    """``env.sim``: :class:`~csar_torchrl.envs.SimUR5Env`'s keyword arguments."""

    footprint_scale: float = option(REQUIRED, range=(0.5, 3), also=(list, tuple),
                                    doc="top enlargement, or [lo, hi] drawn per scene")
    reward_map: bool = option(REQUIRED)
    camera: str = option(REQUIRED, choices=("orthographic", "pinhole"))
    motion: str = option(REQUIRED, choices=("kinematic", "physics"), doc="SimUR5Env's arm motion")
    max_motion_steps: int = steps_option(REQUIRED, doc="physics steps of one arm move")
    reward: str = option(REQUIRED, choices=("graded", "binary", "clearance"))


@dataclass
class RealEnvConfig(EnvConfig):
    """``env.real``: :class:`~csar_torchrl.envs.real.RealUR5Env`'s keyword arguments, its option
    groups as sub-sections (each may be null: the defaults)."""

    reality_gap: float = option(REQUIRED, range=(0, None), also=(dict,),
                                doc="RealityGap scale: 0 none, 1 default")
    camera_resolution: list[int] = option(REQUIRED, items={"range": (1, MAX_CAMERA_SIDE)},
                                          length=(2, 2), doc="simulated camera [width, height]")
    dry_run: bool = option(REQUIRED, doc="log arm commands instead of sending them")
    calibration: str | None = option(REQUIRED, doc="camera calibration file")
    pick: PickOptions | None = option(REQUIRED, target="self")
    motion: MotionOptions | None = option(REQUIRED, target="self")
    reset: ResetOptions | None = option(REQUIRED, target="self")
    recovery: RecoveryOptions | None = option(REQUIRED, target="self")

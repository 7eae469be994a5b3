"""Config schemas: one dataclass per config section, its ranges and choices in field metadata.

As TorchRL's ``torchrl/trainers/algorithms/configs/``, each section a user writes in yaml
(``agent``, ``env.sim``, ``consensus``, ``checkpoint``, ...) is a dataclass next to what it
configures (:class:`~csar_torchrl.training.agent_config.AgentConfig` beside the agent, the
application's sections in :mod:`csar_torchrl.experiments.run_config`). A field's type says what
a value is (``int``, ``float``, ``bool``, ``str``, ``list[...]``, ``X | None`` for nullable);
:func:`option` puts what else holds in its ``metadata``, plain data that the recipe validator
(:mod:`csar_torchrl.experiments.config_validation`) turns into its rules:

* ``range``: ``(lo, hi)``, either may be ``None`` (unbounded); ``lo_open`` / ``hi_open``: strict;
* ``choices``: the allowed values;
* ``items`` / ``length``: for a list, its items' metadata and ``(min, max)`` length;
* ``also``: types accepted as they are (e.g. ``dict`` for a section of a scale's parts);
* ``kind``: a value checked by a named rule (``"object_set"``, ``"device"``, ``"hydra_node"``);
* ``target``: on a field whose type is a schema dataclass, the sub-section is a section of
  keyword arguments for ``target``: ``"self"`` (the dataclass itself: its fields are the known
  keys), ``"_target_"`` (the class the section's own ``_target_`` names) or a dotted path; a
  dataclass field without ``target`` is a plain sub-section (``consensus.order``, ...);
* ``doc``: what the value is, shown in the error.

An application section whose values the recipe's yaml holds has :data:`REQUIRED` (omegaconf's
``"???"``) as its fields' defaults; a library section (the agent's) has the library's defaults.

Every size, count, capacity and period has an upper bound (a value past one is a typo, an extra
0, refused in a second instead of an overflow or a MemoryError after the sim pre-training); the
bounds shared by several sections are here, each with why its number.

Examples:
    >>> from dataclasses import dataclass, fields
    >>> @dataclass
    ... class Demo:
    ...     every: int = option(10, range=(1, MAX_STEPS), doc="period, steps")
    >>> fields(Demo)[0].metadata["range"]
    (1, 1000000)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

__all__ = ["MAX_HEIGHTMAP_SIZE", "MAX_STEPS", "REQUIRED", "SEED_MAX", "check_fields", "option",
           "seed_option", "steps_option"]

#: the default of a field whose value the recipe's yaml gives (omegaconf's ``MISSING``)
REQUIRED = "???"

#: seeds: numpy's legacy seed range (``np.random.seed`` refuses 2**32 and up, and
#: ``seed_everything`` seeds it with ``seed % 2**32``, so larger seeds would alias smaller ones);
#: ``torch.manual_seed`` overflows past 2**64
SEED_MAX = 2**32 - 1
#: iterations, step budgets and step periods: 3700x the paper's T = 270 real-robot steps, over
#: 11 days at the ~1 s a CPU step takes
MAX_STEPS = 1_000_000
#: heightmap side (pixels), of the envs and the net: the paper's 224 x ~2.3; replay,
#: activations and Q map grow with its square. The smallest side depends on the net
#: (:func:`csar_torchrl.modules.min_heightmap_size`)
MAX_HEIGHTMAP_SIZE = 512

_MISSING: Any = dataclasses.MISSING


def option(
    default: Any = _MISSING,
    *,
    default_factory: Any = _MISSING,
    range: tuple[float | None, float | None] | None = None,  # noqa: A002 (the metadata key)
    lo_open: bool = False,
    hi_open: bool = False,
    choices: Sequence[Any] | None = None,
    items: dict[str, Any] | None = None,
    length: tuple[int, int | None] | None = None,
    also: tuple[type, ...] = (),
    kind: str | None = None,
    target: Any = None,
    doc: str = "",
) -> Any:
    """A dataclass ``field`` whose ``metadata`` holds its range, choices and doc (module doc)."""
    meta: dict[str, Any] = {"doc": doc}
    if range is not None:
        meta.update(range=tuple(range), lo_open=lo_open, hi_open=hi_open)
    for key, value in (("choices", None if choices is None else tuple(choices)),
                       ("items", items), ("length", length), ("kind", kind),
                       ("target", target)):
        if value is not None:
            meta[key] = value
    if also:
        meta["also"] = tuple(also)
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def steps_option(default: Any = _MISSING, lo: int = 1, *, doc: str = "") -> Any:
    """A step count or period in ``[lo, MAX_STEPS]``."""
    return option(default, range=(lo, MAX_STEPS), doc=doc)


def seed_option(default: Any = _MISSING, *, doc: str = "") -> Any:
    """A seed in numpy's 32-bit range."""
    return option(default, range=(0, SEED_MAX), doc=doc or "numpy's 32-bit seed range")


def check_fields(config: Any) -> None:
    """Raises ``ValueError`` for a number of ``config`` (a schema dataclass) out of its field's
    ``range`` (or not finite) or a value not among its ``choices``."""
    for f in dataclasses.fields(config):
        value, meta = getattr(config, f.name), f.metadata
        where = f"{type(config).__name__}.{f.name}={value!r}"
        doc = f" ({meta['doc']})" if meta.get("doc") else ""
        if "choices" in meta and value not in meta["choices"]:
            raise ValueError(f"{where}: must be one of {', '.join(map(str, meta['choices']))}"
                             + doc)
        if "range" not in meta or isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        lo, hi = meta["range"]
        low = lo is not None and (value < lo or (meta["lo_open"] and value == lo))
        high = hi is not None and (value > hi or (meta["hi_open"] and value == hi))
        if low or high or not math.isfinite(value):
            want = [f"{'>' if meta['lo_open'] else '>='} {lo}"] if lo is not None else []
            want += [f"{'<' if meta['hi_open'] else '<='} {hi}"] if hi is not None else []
            raise ValueError(f"{where}: must be {' and '.join(want) or 'finite'}" + doc)

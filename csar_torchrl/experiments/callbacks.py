"""The ops of a recipe config's ``callbacks`` list (hydra nodes) for the library's ``Runner``.

The :class:`~csar_torchrl.training.runner.Runner` takes ops that are already built; this is how
a recipe adds its own (e.g. a test's fault injection) without any of that code in the library.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from typing import Any

from hydra.utils import get_object, instantiate

from csar_torchrl.training.runner import DESTINATIONS, Op

__all__ = ["instantiate_callbacks"]


def instantiate_callbacks(specs: Sequence[Any] | None, **kwargs: Any) -> list[tuple[str, Op]]:
    """The ops of a config's ``callbacks`` list, as ``(destination, op)`` pairs.

    Each entry is a hydra node ``{_target_: dotted.path, ...}`` instantiated with ``kwargs``
    (e.g. ``rank``, ``attempt``, ``log``) added; the object made is the op, registered at its
    ``dest`` attribute (default ``"post_step"``). This is how tests inject faults into a run
    without any fault code in the library.

    Raises:
        ValueError: an entry without ``_target_`` or with an unknown ``dest``.

    Examples:
        >>> instantiate_callbacks([{"_target_": "csar_torchrl.training.runner.GroupRates",
        ...                         "names": ["sim0"]}])[0][0]
        'post_step'
    """
    out = []
    for spec in specs or ():
        if not isinstance(spec, Mapping) or "_target_" not in spec:
            raise ValueError(
                f"callbacks entry {spec!r} is not a hydra node. Fix: "
                "callbacks=[{_target_: my.module.MyOp, ...}] (called as op(step=, out=, runner=)).")
        op = instantiate(spec, **_accepted(spec["_target_"], kwargs))
        dest = getattr(op, "dest", "post_step")
        if dest not in DESTINATIONS:
            raise ValueError(f"callback {spec['_target_']}: dest {dest!r} is not one of "
                             f"{DESTINATIONS}.")
        out.append((dest, op))
    return out


def _accepted(target: str, kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``kwargs`` that ``target``'s constructor takes (by name or ``**kw``)."""
    try:
        sig = inspect.signature(get_object(target))
    except (TypeError, ValueError):
        return {}
    params = sig.parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return dict(kwargs)
    return {k: v for k, v in kwargs.items() if k in params}

"""The M agents a :class:`~csar_torchrl.consensus.ConsensusMixer` holds, checked and read.

Either M modules of one architecture, each in its own storage (:func:`check_modules`,
:func:`check_agent_tensors`), or one stacked TensorDict with leading dim M whose leaves are
dense ``[M, ...]`` tensors (:func:`check_stacked`, :func:`stacked_tensors`,
:func:`stacked_mixed_names`). tensordict is imported lazily: a process that only mixes
modules (a distributed worker) never pays for it.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

if TYPE_CHECKING:
    from tensordict import TensorDictBase

__all__ = [
    "check_agent_tensors",
    "check_modules",
    "check_stacked",
    "is_tensordict",
    "stacked_mixed_names",
    "stacked_tensors",
]


def is_tensordict(x: Any) -> bool:
    """Whether ``x`` is a TensorDict, without importing tensordict.

    An object can only be a TensorDict once tensordict is loaded.

    Examples:
        >>> is_tensordict([1, 2])
        False
    """
    td = sys.modules.get("tensordict")
    return td is not None and isinstance(x, td.TensorDictBase)


def _describe(t: torch.Tensor) -> str:
    return f"shape={tuple(t.shape)}, dtype={t.dtype}, device={t.device}"


def check_modules(modules: list) -> None:
    """Raises unless ``modules`` is a non-empty list of ``nn.Module``.

    Examples:
        >>> from torch import nn
        >>> check_modules([nn.Linear(1, 1), nn.Linear(1, 1)])   # valid: no error
    """
    if not modules:
        raise ValueError("no modules given. Fix: pass the M agents' modules (M >= 1).")
    for i, mod in enumerate(modules):
        if not isinstance(mod, nn.Module):
            raise ValueError(
                f"agent {i} is a {type(mod).__name__}, not an nn.Module. Fix: pass the "
                "agents' networks, or one stacked TensorDict."
            )


def check_agent_tensors(per_agent: list[dict[str, torch.Tensor]]) -> None:
    """Raises unless the agents' ``name -> tensor`` dicts match agent 0's and share no storage.

    Matching means the same names in the same order, and per name the same shape, dtype and
    device.

    Examples:
        >>> import torch
        >>> check_agent_tensors([{"w": torch.zeros(2)}, {"w": torch.ones(2)}])  # valid
    """
    ref = per_agent[0]
    for i in range(1, len(per_agent)):
        if list(per_agent[i]) != list(ref):
            missing = sorted(set(ref) - set(per_agent[i]))
            extra = sorted(set(per_agent[i]) - set(ref))
            raise ValueError(
                f"agent {i} has a different parameter structure from agent 0 (missing "
                f"{missing[:5]}, extra {extra[:5]}). Fix: consensus needs M copies of the "
                "same architecture; build every agent from the same constructor and config."
            )
        for name, t0 in ref.items():
            ti = per_agent[i][name]
            if t0.shape != ti.shape or t0.dtype != ti.dtype or t0.device != ti.device:
                raise ValueError(
                    f"agent {i} tensor {name!r} ({_describe(ti)}) differs from agent 0 "
                    f"({_describe(t0)}). Fix: same architecture, dtype and device for all "
                    "agents (for agents on different machines or devices use "
                    "DistributedConsensusMixer)."
                )
    seen: dict[int, int] = {}
    for i, named in enumerate(per_agent):
        for name, t in named.items():
            key = t.data_ptr() if t.numel() else id(t)
            if key in seen and seen[key] != i:
                raise ValueError(
                    f"agents {seen[key]} and {i} share the storage of {name!r}. Fix: every "
                    "agent needs its own copy (copy.deepcopy(net))."
                )
            seen[key] = i


def check_stacked(td: TensorDictBase) -> None:
    """Raises unless ``td`` is a dense stack with a leading agent dim M.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> check_stacked(TensorDict({"w": torch.zeros(2, 3)}, batch_size=[2]))   # valid
    """
    from tensordict import LazyStackedTensorDict

    if isinstance(td, LazyStackedTensorDict):
        raise ValueError(
            "got a lazily stacked TensorDict, whose leaves are not stacked tensors. Fix: "
            "use a dense stack, e.g. TensorDict.from_modules(*modules, as_module=True) "
            "(lazy_stack=False) or torch.stack(tds).contiguous()."
        )
    if td.batch_dims < 1:
        raise ValueError(
            "stacked params need a leading batch dim M (one row per agent). Fix: "
            "TensorDict.from_modules(*modules) gives batch_size [M]."
        )


def stacked_tensors(td: TensorDictBase) -> dict[str, torch.Tensor]:
    """``"a.b" -> leaf`` for every leaf of ``td`` (nested keys joined with dots).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> list(stacked_tensors(TensorDict({"a": {"b": torch.zeros(2)}}, batch_size=[2])))
        ['a.b']
    """
    out = {}
    for k in td.keys(include_nested=True, leaves_only=True):
        out[".".join(k) if isinstance(k, tuple) else k] = td.get(k)
    return out


def stacked_mixed_names(leaves: dict[str, torch.Tensor], *, include_buffers: bool) -> list[str]:
    """The floating leaves a mix touches: ``nn.Parameter`` leaves, and the other floating
    leaves with ``include_buffers`` (or when no leaf is an ``nn.Parameter``).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> leaves = {"w": nn.Parameter(torch.zeros(2)), "mean": torch.zeros(2)}
        >>> stacked_mixed_names(leaves, include_buffers=False)
        ['w']
    """
    any_param = any(isinstance(x, nn.Parameter) for x in leaves.values())
    return [k for k, x in leaves.items() if x.is_floating_point()
            and (isinstance(x, nn.Parameter) or not any_param or include_buffers)]

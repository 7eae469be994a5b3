"""The consensus transform as functions: ``W ** steps`` and one mix of stacked parameters.

:func:`consensus_step` is the transform of :class:`~csar_torchrl.consensus.ConsensusMixer`,
functional (out of place and differentiable by default), on a stacked parameter TensorDict.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .topology import Topology

if TYPE_CHECKING:
    from tensordict import TensorDictBase

__all__ = ["consensus_step", "mixing_matrix_power"]


def mixing_matrix_power(topology_or_w, steps: int = 1) -> torch.Tensor:
    """``W ** steps`` in float64 from a :class:`Topology` or an M x M matrix.

    Examples:
        >>> from csar_torchrl.consensus import Topology, mixing_matrix_power
        >>> mixing_matrix_power(Topology.line(2), 2)
        tensor([[0.5000, 0.5000],
                [0.5000, 0.5000]], dtype=torch.float64)
    """
    if isinstance(topology_or_w, Topology):
        w = topology_or_w.mixing_matrix
    else:
        w = torch.as_tensor(topology_or_w).detach().to("cpu", torch.float64)
        if w.ndim != 2 or w.shape[0] != w.shape[1]:
            raise ValueError(
                f"mixing matrix must be M x M, got shape {tuple(w.shape)}. Fix: pass "
                "Topology(...).mixing_matrix or a Topology."
            )
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}.")
    return torch.linalg.matrix_power(w, steps)


def consensus_step(
    params: TensorDictBase | torch.Tensor,
    W: Topology | torch.Tensor,
    *,
    steps: int = 1,
    inplace: bool = False,
) -> TensorDictBase | torch.Tensor:
    """Functional consensus transform: ``psi_m <- sum_k W_mk psi_k`` on every leaf.

    Args:
        params (TensorDictBase or Tensor): stacked parameters with leading dim M, e.g.
            ``TensorDict.from_modules(*agents)``. Integer and bool leaves are returned
            unchanged.
        W (Topology or Tensor): the mixing matrix ``I - L`` (M x M) or a :class:`Topology`.

    Keyword Args:
        steps (int): apply ``W`` this many times (as ``W ** steps``). Default 1.
        inplace (bool): write the result into ``params`` (under ``no_grad``) instead of returning
            a new TensorDict. Default ``False`` (out of place, differentiable).

    Returns:
        The mixed parameters (``params`` itself when ``inplace``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from csar_torchrl.consensus import Topology, consensus_step
        >>> psi = TensorDict({"w": torch.tensor([[0.0], [3.0]])}, batch_size=[2])
        >>> consensus_step(psi, Topology.complete(2))["w"].flatten().tolist()
        [1.5, 1.5]
    """
    wk = mixing_matrix_power(W, steps)
    m = wk.shape[0]

    def _mix(x: torch.Tensor) -> torch.Tensor:
        if not (x.is_floating_point() or x.is_complex()):
            return x
        if x.shape[:1] != (m,):
            raise ValueError(
                f"leaf of shape {tuple(x.shape)} has no leading agent dim of size M={m}. Fix: "
                "stack the agents' parameters first, e.g. TensorDict.from_modules(*modules)."
            )
        w = wk.to(device=x.device, dtype=x.dtype)
        out = (w @ x.reshape(m, -1)).view_as(x)
        if inplace:
            with torch.no_grad():
                x.copy_(out)
            return x
        return out

    if isinstance(params, torch.Tensor):
        return _mix(params)
    if inplace:
        for key in params.keys(include_nested=True, leaves_only=True):
            _mix(params.get(key))
        return params
    return params.apply(_mix)

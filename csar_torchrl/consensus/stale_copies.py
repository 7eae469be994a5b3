"""Does a module (a TorchRL loss, a wrapper) read an agent's tensors, or copies of them?

A stock TorchRL loss keeps the network's Parameter objects but its own tensor objects for the
buffers (BatchNorm statistics), sharing the net's storage. Whoever replaces the net's tensors
afterwards -- ``module.to()`` to another device or dtype, ``load_state_dict(assign=True)``, a
mixer that re-points ``.data`` -- leaves the loss reading a stale copy. :func:`diverged_copies`
finds such copies by name (under whatever prefix the module holds the net) and storage.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["diverged_copies"]


def _strip(name: str) -> str:
    return name.split(":", 1)[1] if name.startswith(("param:", "buffer:")) else name


def _module_tensors(module: nn.Module) -> dict[str, torch.Tensor]:
    try:
        params = module.named_parameters(remove_duplicate=False)
        buffers = module.named_buffers(remove_duplicate=False)
    except TypeError:  # torchrl's LossModule overrides these without the keyword
        params, buffers = module.named_parameters(), module.named_buffers()
    out = dict(params)
    out.update((n, b) for n, b in buffers if b is not None)
    return out


def _same_storage(a: torch.Tensor, b: torch.Tensor) -> bool:
    return (a.device == b.device and a.shape == b.shape and a.stride() == b.stride()
            and a.data_ptr() == b.data_ptr())


def diverged_copies(agent: dict[str, torch.Tensor], module: nn.Module) -> list[str]:
    """Problems with the way ``module`` holds the tensors ``agent`` (``name -> tensor``).

    Every place where ``module`` holds *all* of the agent's tensors (a prefix ``P`` with
    ``P + name`` present for every name; names may carry ``"param:"`` / ``"buffer:"`` tags) is
    checked, except prefixes with a component starting with ``target`` (a delayed target
    network lags by design): each tensor there must share the agent's storage.

    Returns:
        One line per problem (empty: the module reads the agent's tensors).

    Examples:
        >>> import copy
        >>> from torch import nn
        >>> net = nn.BatchNorm1d(2)
        >>> agent = {n: t for n, t in net.state_dict(keep_vars=True).items()
        ...          if t.is_floating_point()}
        >>> diverged_copies(agent, nn.Sequential(net))
        []
        >>> diverged_copies(agent, nn.Sequential(copy.deepcopy(net)))[0][:40]
        "'0.weight' is a separate copy (max |diff"
    """
    plain = {_strip(n): t for n, t in agent.items()}
    if not plain:
        return []
    held = _module_tensors(module)
    probe = max(plain, key=len)
    prefixes = {n[: len(n) - len(probe)] for n in held
                if n == probe or n.endswith("." + probe)}
    complete = [p for p in prefixes if all(p + n in held for n in plain)]
    online = [p for p in complete
              if not any(c.startswith("target") for c in p.split(".") if c)]
    if not online:
        where = f" (only under {sorted(complete)})" if complete else ""
        return [f"it holds no complete copy of the agent's {len(plain)} mixed tensors{where}; "
                "pass the agent's own loss module, in the agents' order"]
    problems = []
    for p in sorted(online):
        for n, t in plain.items():
            r = held[p + n]
            if _same_storage(r, t):
                continue
            with torch.no_grad():
                diff = float((r.detach().double() - t.detach().to(r.device).double()).abs().max()) \
                    if r.shape == t.shape and r.numel() else float("nan")
            state = "and will not see the next mix" if diff == 0 else "and has diverged"
            problems.append(f"{p + n!r} is a separate copy (max |diff| {diff:.3g} from the "
                            f"agent's {n!r}) {state}")
    return problems

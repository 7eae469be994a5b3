"""The finiteness check a consensus mix runs before it writes anything.

One NaN or inf in one agent reaches every agent in one mix: ``W @ psi`` is a dense product, and
``0 x NaN = NaN``, so even agents that are not its neighbours are poisoned. Both mixers
therefore look at every mixed tensor first and refuse the mix with :class:`NonFiniteAgentError`
(naming the agent and the tensor) before any parameter is written, so the caller can restore
a checkpoint.

The check is cheap: one ``sum()`` per tensor and agent (a single read pass, no allocation; a NaN
or inf makes the sum NaN or inf), stacked per (dtype, device) into one tensor and tested with
one ``torch.isfinite(...).all()``. Only when that fails -- a non-finite value, or a finite
tensor whose sum overflowed -- is every tensor tested element-wise to find (or clear) the
culprit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

__all__ = ["NonFiniteAgentError", "find_nonfinite", "nonfinite_message"]


class NonFiniteAgentError(ValueError):
    """A consensus mix was refused: an agent holds NaN or inf; no parameter was written.

    Attributes:
        agents (dict[int, str]): agent index (or rank) -> the first non-finite tensor's name.
    """

    def __init__(self, message: str, *, agents: Mapping[int, str] | None = None) -> None:
        super().__init__(message)
        self.agents = dict(agents or {})


def _rows_of(t: torch.Tensor | None, num_rows: int | None) -> torch.Tensor | None:
    # None for what the mix itself reports better (a missing or re-shaped tensor)
    if t is None or not t.numel() or (num_rows is not None and t.shape[:1] != (num_rows,)):
        return None
    return t.reshape(1, -1) if num_rows is None else t.reshape(num_rows, -1)


@torch.no_grad()
def find_nonfinite(tensors: Sequence[Mapping[str, torch.Tensor]], names: Sequence[str], *,
                   num_rows: int | None = None) -> dict[int, str]:
    """``{agent: name of its first non-finite tensor}`` for the agents holding NaN / inf.

    Args:
        tensors: one ``name -> tensor`` dict per agent, or (with ``num_rows``) one dict of
            stacked ``[M, ...]`` tensors.
        names: the tensors to check, in order (missing or empty ones are skipped).

    Keyword Args:
        num_rows (int, optional): M, when ``tensors`` is one dict of stacked tensors.

    Returns:
        An empty dict when every value is finite.

    Examples:
        >>> import torch
        >>> agents = [{"w": torch.ones(3)}, {"w": torch.tensor([1.0, float("nan"), 0.0])}]
        >>> find_nonfinite(agents, ["w"])
        {1: 'w'}
        >>> find_nonfinite([{"w": torch.full((2,), 3e38)}], ["w"])  # the sum overflows: finite
        {}
    """
    sums: dict[tuple, list[torch.Tensor]] = {}
    for named in tensors:
        for n in names:
            t = _rows_of(named.get(n), num_rows)
            if t is not None:
                sums.setdefault((t.dtype, t.device), []).append(t.sum(1))
    if all(bool(torch.isfinite(torch.cat(s)).all()) for s in sums.values()):
        return {}
    bad: dict[int, str] = {}
    for i, named in enumerate(tensors):
        for n in names:
            t = _rows_of(named.get(n), num_rows)
            if t is None:
                continue
            ok = torch.isfinite(t).all(1).tolist()
            for row, fine in enumerate(ok):
                if not fine:
                    bad.setdefault(row if num_rows is not None else i, n)
    return dict(sorted(bad.items()))


def nonfinite_message(bad: Mapping[int, str], *, who: str, names: Sequence[str] | None,
                      where: str) -> str:
    """The error text for :class:`NonFiniteAgentError` (``who``: ``"agent"`` or ``"rank"``).

    Examples:
        >>> nonfinite_message({2: "param:w"}, who="agent", names=None, where="mix 0")[:52]
        'consensus mix 0 refused: agent 2 holds NaN or inf in'
    """
    def label(i: int) -> str:
        return f"{who} {i}" + (f" ({names[i]!r})" if names is not None else "")

    parts = [f"{label(i)} holds NaN or inf in {n!r}" for i, n in bad.items()]
    return (
        f"consensus {where} refused: " + "; ".join(parts) + ". Mixing would spread it to every "
        "agent (W psi is a dense product: 0 x NaN = NaN), so no parameter of any agent was "
        "written. Fix: restore the agents from their last checkpoint and lower the learning "
        "rate (or clip the gradients); the values came from the last optimizer step or a "
        "loaded state."
    )

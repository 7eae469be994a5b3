"""Loading a pre-trained model into an agent as a run's start.

The pre-training and its cache (``<cache_dir>/<key>/level_0.50.pt``) are the application's
(:mod:`csar_torchrl.experiments.pretrain`); this is the part the library needs: the networks of a
saved agent state copied into a fresh agent.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["load_pretrained"]


def load_pretrained(agent: Any, state: Mapping[str, Any]) -> None:
    """Loads a pre-trained agent state's online and target networks into ``agent``.

    Only the networks are taken (optimizer state, epsilon and counters start fresh: the
    fine-tuning phase is a new training run); the copy is in place, so a ``ConsensusMixer`` built
    before or after still sees the agent's tensors.
    """
    _load_grown(agent.net, state["net"])
    _load_grown(agent.loss_module, state["loss"])
    averaged = getattr(agent, "averaged_net", None)
    if averaged is not None:  # until its first update the average must be the start, not the
        _load_grown(averaged.module, state["net"])  # initial weights (its first update copies)


def _load_grown(module: Any, state: Mapping[str, Any]) -> None:
    """``module.load_state_dict(state)``, where ``module`` may also hold a
    :class:`~csar_torchrl.modules.SuctionNet` refinement the start lacks (a start pre-trained
    with ``refine_width=0``): those parameters keep their initial values, whose residual is
    zero, so the loaded net computes the start's Q map. Any other difference is an error."""
    missing, unexpected = module.load_state_dict(state, strict=False)
    grown = [k for k in missing if ".refine." in f".{k}"]
    if unexpected or len(grown) != len(missing):
        others = [k for k in missing if k not in grown]
        raise RuntimeError(
            f"the pre-trained state does not fit this agent's network: missing "
            f"{others[:3]}, unexpected {list(unexpected)[:3]}; pre-train with the same net "
            "config (only a SuctionNet refinement may be added after pre-training).")

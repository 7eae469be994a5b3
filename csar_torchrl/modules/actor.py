"""Q-value actor and epsilon-greedy exploration over a pixel action space."""

from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule, QValueActor

from csar_torchrl.modules.exploration import PixelEGreedyModule

__all__ = ["QMapFlatten", "make_q_actor", "make_exploration_module", "make_policies"]

OBS_KEYS = ("color_heightmap", "depth_heightmap")
ACTION_MASK_KEY = "action_mask"


class QMapFlatten(nn.Module):
    """Runs a Q-map network and flattens ``[*B, 1, H, W]`` to action values ``[*B, H*W]``.

    The row-major flattening matches the env's action index ``i * W + j``.

    Args:
        net (nn.Module): a network ``(color, depth) -> Q map [*B, 1, H, W]``, e.g. SuctionNet.
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, color_heightmap: torch.Tensor, depth_heightmap: torch.Tensor) -> torch.Tensor:
        return self.net(color_heightmap, depth_heightmap).flatten(-3)


def _check_spec(action_spec: Categorical) -> Categorical:
    if not isinstance(action_spec, Categorical):
        raise ValueError(
            f"action_spec must be a torchrl Categorical(H*W) spec (pixel index i*W + j), got "
            f"{type(action_spec).__name__}; pass env.action_spec of a csar_torchrl env."
        )
    spec = action_spec.clone()
    # an env built with action_mask=True keeps its current mask on the spec; the actors read
    # the mask of each step from "action_mask" instead, so a copied (stale) mask must not stay
    spec.update_mask(None)
    return spec


def make_q_actor(
    net: nn.Module, *, action_spec: Categorical, use_action_mask: bool = False
) -> QValueActor:
    """Wraps a Q-map network into a greedy TorchRL ``QValueActor`` over ``Categorical(H*W)``.

    Reads ``"color_heightmap"`` and ``"depth_heightmap"`` (and ``"action_mask"`` when
    ``use_action_mask``), writes ``"action_value"``, ``"chosen_action_value"`` and ``"action"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> actor = make_q_actor(SuctionNet("lite", heightmap_size=16),
        ...                      action_spec=Categorical(256))
        >>> td = TensorDict(color_heightmap=torch.zeros(3, 16, 16, dtype=torch.uint8),
        ...                 depth_heightmap=torch.zeros(1, 16, 16))
        >>> actor.eval()(td)["action"].shape
        torch.Size([])
    """
    spec = _check_spec(action_spec)
    return QValueActor(
        QMapFlatten(net),
        in_keys=list(OBS_KEYS),
        spec=spec,
        action_mask_key=ACTION_MASK_KEY if use_action_mask else None,
    )


def make_exploration_module(
    *,
    action_spec: Categorical,
    eps_init: float = 0.5,
    eps_end: float = 0.1,
    annealing_num_steps: int = 270,
    use_action_mask: bool = False,
    local_fraction: float = 0.0,
    local_sigma: float = 1.5,
) -> EGreedyModule:
    """Epsilon-greedy exploration: epsilon anneals linearly from ``eps_init`` to ``eps_end``.

    Each ``module.step()`` moves epsilon by ``(eps_init - eps_end) / annealing_num_steps``.
    Random actions respect ``"action_mask"`` when ``use_action_mask``. With ``local_fraction``
    > 0 that share of the random actions goes next to the greedy pixel (Gaussian offset of
    ``local_sigma`` pixels, :class:`~csar_torchrl.modules.exploration.PixelEGreedyModule`;
    the Q-map must be square); 0 is TorchRL's ``EGreedyModule``.
    """
    if not 0.0 <= eps_end <= eps_init <= 1.0:
        raise ValueError(
            f"need 0 <= eps_end <= eps_init <= 1, got eps_init={eps_init}, eps_end={eps_end}."
        )
    if annealing_num_steps < 1:
        raise ValueError(f"annealing_num_steps must be >= 1, got {annealing_num_steps}.")
    mask_key = ACTION_MASK_KEY if use_action_mask else None
    if local_fraction == 0:
        return EGreedyModule(
            spec=_check_spec(action_spec),
            eps_init=eps_init,
            eps_end=eps_end,
            annealing_num_steps=annealing_num_steps,
            action_mask_key=mask_key,
        )
    n = int(action_spec.space.n)
    side = math.isqrt(n)
    if side * side != n:
        raise ValueError(f"local exploration needs a square Q-map; the action spec has {n} "
                         "pixels. Fix: local_fraction=0, or a square heightmap.")
    return PixelEGreedyModule(
        _check_spec(action_spec), grid_shape=(side, side), eps_init=eps_init,
        eps_end=eps_end, annealing_num_steps=annealing_num_steps,
        local_fraction=local_fraction, local_sigma=local_sigma, action_mask_key=mask_key)


def make_policies(
    net: nn.Module,
    *,
    action_spec: Categorical,
    eps_init: float = 0.5,
    eps_end: float = 0.1,
    annealing_num_steps: int = 270,
    use_action_mask: bool = False,
    local_fraction: float = 0.0,
    local_sigma: float = 1.5,
) -> tuple[QValueActor, TensorDictSequential, EGreedyModule]:
    """Builds ``(greedy_actor, exploring_policy, egreedy_module)`` sharing one network.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_policies
        >>> greedy, policy, egreedy = make_policies(SuctionNet("lite", heightmap_size=16),
        ...                                         action_spec=Categorical(256))
        >>> float(egreedy.eps)
        0.5
    """
    actor = make_q_actor(net, action_spec=action_spec, use_action_mask=use_action_mask)
    egreedy = make_exploration_module(
        action_spec=action_spec,
        eps_init=eps_init,
        eps_end=eps_end,
        annealing_num_steps=annealing_num_steps,
        use_action_mask=use_action_mask,
        local_fraction=local_fraction,
        local_sigma=local_sigma,
    )
    return actor, TensorDictSequential(actor, egreedy), egreedy

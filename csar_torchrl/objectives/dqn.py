"""Pixel-wise DQN loss set-up and target-network updaters.

TD target (paper, Eq. 2):  Y = r + gamma * max_a' Q(s', a'; psi^-)      (TD0, gamma = 0.5)
Loss:                      Huber(Q(s, a; psi) - Y) at the executed pixel a only.

Both are TorchRL's ``DQNLoss``: it gathers the executed pixel from the ``[B, H*W]`` action values,
so every other pixel of the Q map carries zero gradient.

Optional dense term (:class:`DenseRewardDQNLoss`, not in the paper): where a simulator supplies
the reward ``R(s, a')`` of *every* pixel (``"reward_map"``, from its ground truth), each pixel is
also regressed onto ``R(s, a') + B``, with ``B = Y - r`` the executed pick's bootstrap term:

    loss = Huber(Q(s, a) - Y)  +  w * mean_a' Huber(Q(s, a') - (R(s, a') + B))
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, ValueEstimators
from torchrl.objectives.utils import distance_loss

__all__ = [
    "make_dqn_loss",
    "DenseRewardDQNLoss",
    "tie_loss_buffers",
    "HardTargetUpdate",
    "SoftTargetUpdate",
    "make_target_updater",
]


def tie_loss_buffers(loss_module: DQNLoss, net: torch.nn.Module) -> int:
    """Makes ``net``'s buffers the very tensor objects that ``loss_module`` holds.

    ``DQNLoss`` keeps the network's Parameter objects but wraps its buffers (BatchNorm running
    statistics) in new tensors sharing the same storage. Code that rebinds ``buffer.data`` on the
    net would silently detach the loss's copy. After this call the net's buffers and the loss's
    online buffers are identical objects. The consensus mixer does not need it (it writes in
    place, into the shared storage; ``ConsensusMixer.verify`` checks a loss module).

    Returns:
        the number of buffers tied.
    """
    by_ptr = {}
    for module in net.modules():
        for name, buf in module._buffers.items():
            if buf is not None and buf.numel() > 0:
                by_ptr[(buf.data_ptr(), buf.dtype, tuple(buf.shape))] = (module, name)
    tied = 0
    for _, value in loss_module.value_network_params.items(True, True):
        if isinstance(value, torch.nn.Parameter) or value.numel() == 0:
            continue
        hit = by_ptr.get((value.data_ptr(), value.dtype, tuple(value.shape)))
        if hit is not None:
            module, name = hit
            module._buffers[name] = value
            tied += 1
    return tied


class DenseRewardDQNLoss(DQNLoss):
    """TorchRL's ``DQNLoss`` plus a dense regression of the whole Q map where a reward map is given.

    A batch with ``reward_map_key`` (float ``[B, H, W]`` or ``[B, H*W]``: the reward a pick at
    each pixel would have earned in state ``s``, already scaled like ``("next", "reward")``) adds

        w * mean over pixels a' of Huber(Q(s, a') - (R(s, a') + B)),   B = Y - r

    to the loss, ``Y`` the executed pick's TD target and ``r`` its reward, i.e. every pixel is
    given the executed pick's continuation value (after a pick the scene changes by at most one
    object). A batch without the key (a real robot's: nobody knows the reward of the picks it
    did not make) gets exactly ``DQNLoss``. The online Q map is the one ``DQNLoss`` computes
    (read with a forward hook, no second forward); ``B`` costs one more forward of the target
    network, without gradients.

    Args:
        value_network: the greedy Q-value actor, as for ``DQNLoss``.

    Keyword Args:
        dense_reward_weight (float): ``w`` (> 0).
        reward_map_key: the batch key of the reward map.
        **kwargs: ``DQNLoss`` keyword arguments.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> from csar_torchrl.objectives import make_dqn_loss
        >>> net = SuctionNet("lite", heightmap_size=16)
        >>> loss = make_dqn_loss(make_q_actor(net, action_spec=Categorical(256)),
        ...                      dense_reward_weight=1.0)
        >>> obs = lambda: {"color_heightmap": torch.zeros(2, 3, 16, 16, dtype=torch.uint8),
        ...                "depth_heightmap": torch.zeros(2, 1, 16, 16)}
        >>> batch = TensorDict({**obs(), "action": torch.tensor([0, 5]),
        ...                     "reward_map": torch.zeros(2, 16, 16),
        ...                     "next": {**obs(), "reward": torch.zeros(2, 1),
        ...                              "done": torch.zeros(2, 1, dtype=torch.bool),
        ...                              "terminated": torch.zeros(2, 1, dtype=torch.bool)}},
        ...                    batch_size=[2])
        >>> sorted(loss(batch).keys())
        ['loss', 'loss_dense']
    """

    def __init__(self, value_network, *, dense_reward_weight: float,
                 reward_map_key: str = "reward_map", **kwargs) -> None:
        weight = float(dense_reward_weight)
        if not (weight > 0.0 and weight < float("inf")):
            raise ValueError(f"dense_reward_weight must be a finite number > 0, got "
                             f"{dense_reward_weight!r}; use make_dqn_loss(...) without it for "
                             "the plain DQN loss.")
        super().__init__(value_network, **kwargs)
        self.dense_reward_weight = weight
        self.reward_map_key = reward_map_key

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        if self.reward_map_key not in tensordict.keys():
            return super().forward(tensordict)
        outputs: list[TensorDictBase] = []
        hook = self.value_network.register_forward_hook(
            lambda _module, _args, out: outputs.append(out))
        try:
            td_out = super().forward(tensordict)
        finally:
            hook.remove()
        # DQNLoss runs the online network first, on the batch itself
        q_map = outputs[0].get(self.tensor_keys.action_value)
        rewards = tensordict.get(self.reward_map_key).reshape(q_map.shape).to(q_map.dtype)
        with torch.no_grad():
            target = self.value_estimator.value_estimate(
                tensordict.clone(False), target_params=self.target_value_network_params
            ).reshape(-1, 1)
            reward = tensordict.get(("next", self.tensor_keys.reward)).reshape(-1, 1)
            dense_target = rewards + (target - reward.to(target.dtype)).to(q_map.dtype)
        dense = distance_loss(q_map, dense_target, self.loss_function).mean()
        td_out.set("loss", td_out.get("loss") + self.dense_reward_weight * dense)
        td_out.set("loss_dense", dense.detach())
        return td_out


def make_dqn_loss(
    actor: QValueActor,
    *,
    gamma: float = 0.5,
    loss_function: str = "smooth_l1",
    delay_value: bool = True,
    double_dqn: bool = False,
    dense_reward_weight: float = 0.0,
) -> DQNLoss:
    """TorchRL ``DQNLoss`` with Huber loss, a delayed target network and a TD0 estimator.

    Args:
        actor (QValueActor): the greedy Q-value actor (see ``make_q_actor``).

    Keyword Args:
        gamma (float): discount, 0.5 in the paper.
        loss_function (str): ``"smooth_l1"`` (Huber, paper), ``"l2"`` or ``"l1"``.
        delay_value (bool): use a target network psi^- (paper: yes).
        double_dqn (bool): Double-DQN target (not in the paper).
        dense_reward_weight (float): > 0: a :class:`DenseRewardDQNLoss` with this weight
            (batches with a ``"reward_map"`` also regress every pixel); 0: plain ``DQNLoss``.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> from csar_torchrl.objectives import make_dqn_loss
        >>> net = SuctionNet("lite", heightmap_size=16)
        >>> loss = make_dqn_loss(make_q_actor(net, action_spec=Categorical(256)))
        >>> loss.value_estimator.gamma.item()
        0.5
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}; the paper uses 0.5.")
    kwargs = dict(loss_function=loss_function, delay_value=delay_value, double_dqn=double_dqn)
    if dense_reward_weight != 0.0:
        loss = DenseRewardDQNLoss(actor, dense_reward_weight=dense_reward_weight, **kwargs)
    else:
        loss = DQNLoss(actor, **kwargs)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


def _buffer_pairs(loss_module: DQNLoss):
    src = loss_module.value_network_params
    tgt = loss_module.target_value_network_params
    for key, value in src.items(True, True):
        if not isinstance(value, torch.nn.Parameter):
            yield value, tgt.get(key)


class HardTargetUpdate(HardUpdate):
    """Copies the online network into the target every ``interval`` optimizer steps.

    TorchRL's ``HardUpdate(value_network_update_interval=k)`` copies every ``k + 1`` steps and
    copies parameters only; here ``interval=k`` means after steps k, 2k, 3k, ... and, with
    ``include_buffers``, the BatchNorm running statistics are copied too, so the target is an
    exact copy of the online net.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> from csar_torchrl.objectives import HardTargetUpdate, make_dqn_loss
        >>> loss = make_dqn_loss(make_q_actor(SuctionNet("lite", heightmap_size=16),
        ...                                   action_spec=Categorical(256)))
        >>> updater = HardTargetUpdate(loss, interval=10)
        >>> updater.interval
        10
    """

    def __init__(self, loss_module: DQNLoss, *, interval: int = 10, include_buffers: bool = True):
        if int(interval) < 1:
            raise ValueError(f"target update interval must be >= 1 step, got {interval}.")
        super().__init__(loss_module, value_network_update_interval=int(interval) - 1)
        self.interval = int(interval)
        self.include_buffers = include_buffers

    def step(self) -> None:
        copy_now = self.counter == self.value_network_update_interval
        super().step()
        if copy_now and self.include_buffers:
            with torch.no_grad():
                for src, tgt in _buffer_pairs(self.loss_module):
                    tgt.copy_(src)


class SoftTargetUpdate(SoftUpdate):
    """Polyak update ``psi^- <- (1 - tau) psi^- + tau psi`` after every optimizer step.

    With ``include_buffers``, floating-point buffers are averaged the same way and integer buffers
    (``num_batches_tracked``) copied.
    """

    def __init__(self, loss_module: DQNLoss, *, tau: float = 0.05, include_buffers: bool = True):
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"soft target update needs 0 < tau <= 1, got {tau}.")
        super().__init__(loss_module, tau=tau)
        self.tau = float(tau)
        self.include_buffers = include_buffers

    def step(self) -> None:
        super().step()
        if self.include_buffers:
            with torch.no_grad():
                for src, tgt in _buffer_pairs(self.loss_module):
                    if tgt.is_floating_point():
                        tgt.lerp_(src, self.tau)
                    else:
                        tgt.copy_(src)


def make_target_updater(
    loss_module: DQNLoss, *, kind: str = "hard", interval: int = 10, tau: float = 0.05
) -> HardTargetUpdate | SoftTargetUpdate:
    """``kind="hard"``: copy every ``interval`` steps; ``kind="soft"``: Polyak with ``tau``."""
    if kind == "hard":
        return HardTargetUpdate(loss_module, interval=interval)
    if kind == "soft":
        return SoftTargetUpdate(loss_module, tau=tau)
    raise ValueError(f"target_update must be 'hard' or 'soft', got {kind!r}.")

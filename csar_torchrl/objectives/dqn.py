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

import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, LossModule, SoftUpdate, ValueEstimators
from torchrl.objectives.utils import distance_loss

__all__ = [
    "make_dqn_loss",
    "DenseRewardDQNLoss",
    "HardTargetUpdate",
    "SoftTargetUpdate",
    "make_target_updater",
    "TargetBufferSyncWarning",
]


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

    The loss checks its target updater at its first forward after one was made: a stock
    TorchRL ``HardUpdate`` / ``SoftUpdate`` on a network with BatchNorm statistics (which they
    never copy) gets a :class:`TargetBufferSyncWarning`; use :class:`HardTargetUpdate` or
    :class:`SoftTargetUpdate` (:func:`make_target_updater`).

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
    loss.register_forward_pre_hook(_check_target_updater)
    return loss




class TargetBufferSyncWarning(UserWarning):
    """A target updater that does not copy the value network's BatchNorm statistics.

    TorchRL's ``HardUpdate`` and ``SoftUpdate`` copy the target's buffers once, when they are
    built, and afterwards update the parameters only: the target's weights follow the online
    network while its ``running_mean`` / ``running_var`` stay at their first values (or drift
    with the target's own train-mode forwards). A loss from :func:`make_dqn_loss` warns once,
    at its first forward after such an updater was made.
    """


# set on a loss by the csar updaters, and once the loss has checked its updater
_SYNCED_BY_CSAR = "_csar_target_buffers_synced"
_CHECKED = "_csar_target_updater_checked"


def _target_pairs(loss_module: LossModule):
    """``(name, source, target)`` for every buffer of every delayed network of the loss."""
    names = [name for name, _ in loss_module.named_children()
             if name.startswith("target_") and name.endswith("_params")]
    for target_name in names:
        source = getattr(loss_module, target_name[len("target_"):])
        target = getattr(loss_module, target_name)
        for key, value in source.items(True, True):
            if not isinstance(value, torch.nn.Parameter) and value.numel() > 0:
                yield key, value, target.get(key)


def _check_target_updater(loss_module: LossModule, args) -> None:
    state = loss_module.__dict__
    if state.get(_CHECKED) or torch.compiler.is_compiling():
        return
    associated = loss_module._has_update_associated
    if not associated or not all(associated.values()):
        return  # no updater made yet (TorchRL's own forward pre-hook warns about that)
    state[_CHECKED] = True
    if state.get(_SYNCED_BY_CSAR):
        return
    stale = sorted({key[-1] for key, src, _ in _target_pairs(loss_module)
                    if src.is_floating_point()})
    if stale:
        warnings.warn(TargetBufferSyncWarning(
            f"{type(loss_module).__name__}: its value network has BatchNorm buffers "
            f"({', '.join(stale)}) that a stock TorchRL HardUpdate/SoftUpdate never copies "
            "into the target after it is built: the target's weights follow the online net, "
            "its running statistics do not. Use csar_torchrl.objectives.HardTargetUpdate(loss, "
            "every=k + 1) (the timing of HardUpdate(value_network_update_interval=k)) or "
            "SoftTargetUpdate(loss, tau=tau), which copy them too."), stacklevel=2)


def _check_every(every: int | None, where: str) -> int:
    every = 10 if every is None else every
    if isinstance(every, bool) or int(every) != every or every < 1:
        raise ValueError(f"{where}: every must be an integer >= 1 optimizer step, got {every!r}.")
    return int(every)


class HardTargetUpdate(HardUpdate):
    """Copies the online network into the target after every ``every`` optimizer steps.

    A drop-in for TorchRL's ``HardUpdate`` (same base class, ``state_dict`` and
    ``counter``; any loss with a delayed network, a stock ``DQNLoss`` included) that differs
    in two ways:

    * **When.** ``every=k`` copies in the ``step()`` calls k, 2k, 3k, ...
      ``HardUpdate(value_network_update_interval=k)`` copies in the calls k+1, 2(k+1), ...
      (its counter counts k calls *between* copies): ``HardTargetUpdate(loss, every=k + 1)``
      has its timing.
    * **What.** With ``include_buffers`` (the default) each copy includes the buffers
      (BatchNorm ``running_mean`` / ``running_var`` / ``num_batches_tracked``), so the target
      is an exact copy of the online net. ``HardUpdate`` copies the parameters only (the
      buffers once, when it is built); see :class:`TargetBufferSyncWarning`.

    Args:
        loss_module: the loss whose ``target_*_params`` are updated.

    Keyword Args:
        every (int): copy after this many ``step()`` calls (>= 1; default 10).
        include_buffers (bool): copy the buffers too.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> from csar_torchrl.objectives import HardTargetUpdate, make_dqn_loss
        >>> loss = make_dqn_loss(make_q_actor(SuctionNet("lite", heightmap_size=16),
        ...                                   action_spec=Categorical(256)))
        >>> updater = HardTargetUpdate(loss, every=3)
        >>> copies = []
        >>> for step in range(1, 8):
        ...     copy_now = updater.copies_on_next_step
        ...     updater.step()
        ...     if copy_now:
        ...         copies.append(step)
        >>> copies
        [3, 6]
        >>> updater.value_network_update_interval   # TorchRL's name for the same timing
        2
    """

    def __init__(self, loss_module: LossModule, *, every: int | None = None,
                 include_buffers: bool = True) -> None:
        every = _check_every(every, "HardTargetUpdate")
        super().__init__(loss_module, value_network_update_interval=every - 1)
        self.every = every
        self.include_buffers = bool(include_buffers)
        loss_module.__dict__[_SYNCED_BY_CSAR] = True

    @property
    def copies_on_next_step(self) -> bool:
        """Whether the next :meth:`step` copies the online network."""
        return self.counter == self.value_network_update_interval

    def step(self) -> None:
        copy_now = self.copies_on_next_step
        super().step()
        if copy_now and self.include_buffers:
            with torch.no_grad():
                for _, src, tgt in _target_pairs(self.loss_module):
                    tgt.copy_(src)


class SoftTargetUpdate(SoftUpdate):
    """Polyak update ``psi^- <- (1 - tau) psi^- + tau psi`` after every optimizer step.

    TorchRL's ``SoftUpdate(loss, tau=tau)`` with, under ``include_buffers`` (the default), the
    buffers updated too: floating-point ones (BatchNorm running statistics) averaged the same
    way, integer ones (``num_batches_tracked``) copied. ``SoftUpdate`` averages the parameters
    only; see :class:`TargetBufferSyncWarning`.

    Args:
        loss_module: the loss whose ``target_*_params`` are updated.

    Keyword Args:
        tau (float): ``0 < tau <= 1``.
        include_buffers (bool): update the buffers too.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> from csar_torchrl.objectives import SoftTargetUpdate, make_dqn_loss
        >>> loss = make_dqn_loss(make_q_actor(SuctionNet("lite", heightmap_size=16),
        ...                                   action_spec=Categorical(256)))
        >>> SoftTargetUpdate(loss, tau=0.05).eps   # TorchRL's eps = 1 - tau
        0.95
    """

    def __init__(self, loss_module: LossModule, *, tau: float = 0.05,
                 include_buffers: bool = True) -> None:
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"soft target update needs 0 < tau <= 1, got {tau}.")
        super().__init__(loss_module, tau=tau)
        self.tau = float(tau)
        self.include_buffers = bool(include_buffers)
        loss_module.__dict__[_SYNCED_BY_CSAR] = True

    def step(self) -> None:
        super().step()
        if self.include_buffers:
            with torch.no_grad():
                for _, src, tgt in _target_pairs(self.loss_module):
                    if tgt.is_floating_point():
                        tgt.lerp_(src, self.tau)
                    else:
                        tgt.copy_(src)


def make_target_updater(
    loss_module: LossModule, *, kind: str = "hard", every: int | None = None,
    tau: float = 0.05,
) -> HardTargetUpdate | SoftTargetUpdate:
    """The target updater of a loss; both copy the BatchNorm statistics too.

    Args:
        loss_module: the loss whose target network is updated.

    Keyword Args:
        kind (str): ``"hard"``: :class:`HardTargetUpdate` (a copy after every ``every`` steps,
            default 10); ``"soft"``: :class:`SoftTargetUpdate` (Polyak with ``tau``).
        every (int): the hard update's period in optimizer steps.
        tau (float): the soft update's rate.

    Examples:
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet, make_q_actor
        >>> from csar_torchrl.objectives import make_dqn_loss, make_target_updater
        >>> loss = make_dqn_loss(make_q_actor(SuctionNet("lite", heightmap_size=16),
        ...                                   action_spec=Categorical(256)))
        >>> make_target_updater(loss, kind="hard", every=10).every
        10
    """
    if kind == "hard":
        every = _check_every(every, "make_target_updater")
        return HardTargetUpdate(loss_module, every=every)
    if kind == "soft":
        return SoftTargetUpdate(loss_module, tau=tau)
    raise ValueError(f"target_update must be 'hard' or 'soft', got {kind!r}.")

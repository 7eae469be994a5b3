"""The ``agent`` config section: :class:`AgentConfig`, what a :class:`PixelDQNAgent` is built from.

One dataclass holds the agent's options, their defaults, types, ranges and choices (in the
fields' ``metadata``, see :mod:`csar_torchrl.schema`): the agent takes it
(``PixelDQNAgent(net, action_spec=..., config=AgentConfig(...))``), its checkpoints hold its
``dataclasses.asdict`` and the recipe validator reads its fields (the yaml ``agent``,
``real_agent`` and ``pretrain.agent`` sections are its keyword arguments).

Examples:
    >>> from csar_torchrl.training import AgentConfig
    >>> AgentConfig(batch_size=2).batch_size
    2
    >>> AgentConfig(batch_size=-1)
    Traceback (most recent call last):
    ...
    ValueError: AgentConfig.batch_size=-1: must be >= 0 and <= 512 (replayed transitions per step)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from csar_torchrl.modules.precision import PRECISIONS
from csar_torchrl.schema import check_fields, option, steps_option

__all__ = ["MAX_BATCH_SIZE", "MAX_REPLAY_CAPACITY", "AgentConfig"]

#: transitions in a replay: the prioritized sampler's sum tree holds them all from the start and
#: LazyTensorStorage allocates them at the first add (the validator also bounds their memory)
MAX_REPLAY_CAPACITY = 1_000_000
#: replayed transitions per step: the recipes replay 2 to 16; each one goes through both trunks
#: with its activations kept for the backward pass, so 512 at 224x224 is already many GB
MAX_BATCH_SIZE = 512
_UNIT = {"range": (0, 1)}


@dataclass
class AgentConfig:
    """A :class:`~csar_torchrl.training.PixelDQNAgent`'s options (the ``agent`` yaml section).

    Keyword Args:
        gamma (float): discount (paper 0.5).
        lr (float): learning rate (paper 1e-4).
        optimizer (str): ``"sgd"`` (with ``momentum``, as in VPG) or ``"adam"``.
        momentum (float): SGD momentum.
        weight_decay (float): L2 weight decay.
        eps_init, eps_end (float): epsilon-greedy start and end (paper 0.5 -> 0.1).
        annealing_num_steps (int): optimizer steps over which epsilon anneals.
        explore_local_fraction (float): share of the exploring (epsilon) picks made next to
            the greedy pixel instead of uniformly (0, the default: TorchRL's
            ``EGreedyModule``; :class:`~csar_torchrl.modules.PixelEGreedyModule`).
        explore_local_sigma (float): standard deviation of a local pick's offset from the
            greedy pixel, in heightmap pixels.
        target_update (str): ``"hard"`` (copy the net, BatchNorm statistics included, after
            every ``target_update_interval`` steps) or ``"soft"`` (Polyak with ``tau`` every
            step, BatchNorm statistics included); see
            :func:`~csar_torchrl.objectives.make_target_updater`.
        target_update_interval (int): hard-update period ``k`` in optimizer steps: copies after
            steps k, 2k, ... (:class:`~csar_torchrl.objectives.HardTargetUpdate` ``every=k``;
            TorchRL's ``HardUpdate(value_network_update_interval=k - 1)`` has this timing).
        tau (float): soft-update rate.
        replay_capacity (int): replay size.
        batch_size (int): replayed transitions per step; each step trains on the newest
            transition plus ``batch_size`` replayed ones (0: newest only).
        prioritized (bool): TD-error prioritised replay.
        alpha, beta (float): prioritisation exponents.
        storage (str): ``"tensor"`` (RAM) or ``"memmap"`` (disk, under ``storage_dir``).
        storage_dir (path, optional): memmap folder.
        reward_scale (float): rewards are multiplied by this in the loss (stored unscaled), e.g.
            1/2000 keeps the paper's 0..2000 rewards in the Huber loss's quadratic zone.
        loss_function (str): ``"smooth_l1"`` (Huber, paper), ``"l2"`` or ``"l1"``.
        dense_reward_weight (float): > 0: transitions that carry a ``"reward_map"`` (a
            simulator's ground-truth reward of every pixel, ``SimUR5Env(reward_map=True)``)
            also regress the whole Q map onto it, with this weight
            (:class:`~csar_torchrl.objectives.DenseRewardDQNLoss`; scaled by
            ``reward_scale``); transitions without one (a real robot's) train as before.
            0 (the default): the paper's loss.
        augment (bool): train on a random flip / quarter turn of every transition of the batch
            (:class:`~csar_torchrl.data.RandomD4`; the Q-map is equivariant to the 8 symmetries
            of the square heightmap). Draws from torch's global RNG (checkpointed).
        average_decay (float): keep an exponential moving average of the network's parameters
            and BatchNorm statistics (``torch.optim.swa_utils.AveragedModel``), updated after
            every step once the parameters are final (after the consensus mix), with this
            decay; ``0`` (the default) keeps none. It is the policy to deploy
            (:meth:`~csar_torchrl.training.PixelDQNAgent.deployed_actor`): one SGD step's noise
            moves a frozen greedy policy a lot, and the average over the last
            ~``1 / (1 - decay)`` steps moves it less. It never trains, acts during training or
            takes part in consensus.
        use_action_mask (bool): respect ``"action_mask"`` (bool ``[H*W]``) in greedy and random
            actions and in the target's max.
        act_in_eval_mode (bool): select actions with BatchNorm in eval mode (running statistics).
            Acting then runs on the agent's ``acting_net``, an
            :class:`~csar_torchrl.modules.InferenceCopy` of the net (BatchNorm folded, cast to
            the compute dtype once per change of the net, channels_last), under
            ``torch.inference_mode``.
        precision (str): ``"fp32"``, ``"bf16"`` or ``"auto"``. bf16 computes in bfloat16
            (training under ``torch.autocast``, acting on a bf16 inference copy) while the
            master weights, gradients, optimizer state, consensus mixing and checkpoints stay
            float32. ``"auto"`` picks bf16 only where the device has native bf16 (AMX /
            AVX512-BF16 CPUs, GPUs of compute capability >= 8.0) and logs the choice; on
            other CPUs bf16 is emulated and slower. The agent's ``config`` holds the resolved
            value. Defaults to ``"auto"`` (bf16 learned as well as fp32 in
            ``benchmarks/bench_precision_learning.py``; see docs/performance.md).
        device (str): torch device of the network and the replay storage (a ``torch.device``
            is stored as its string). On an accelerator (``"cuda"``) the agent's ``backward``
            returns its metrics as 0-d tensors so that the step does not wait for the device.
    """

    gamma: float = option(0.5, **_UNIT, doc="discount factor")
    lr: float = option(1e-4, range=(0, None), lo_open=True, doc="learning rate")
    optimizer: str = option("sgd", choices=("sgd", "adam"))
    momentum: float = option(0.9, range=(0, 1), hi_open=True)
    weight_decay: float = option(0.0, range=(0, None))
    eps_init: float = option(0.5, **_UNIT, doc="initial exploration rate")
    eps_end: float = option(0.1, **_UNIT, doc="final exploration rate")
    annealing_num_steps: int = steps_option(270)
    explore_local_fraction: float = option(
        0.0, **_UNIT, doc="share of the epsilon picks next to the greedy pixel (0: uniform only)")
    explore_local_sigma: float = option(1.5, range=(0, None), lo_open=True,
                                        doc="offset std of a local pick, in pixels")
    target_update: str = option("hard", choices=("hard", "soft"))
    target_update_interval: int = steps_option(10)
    tau: float = option(0.05, range=(0, 1), lo_open=True)
    replay_capacity: int = option(10_000, range=(1, MAX_REPLAY_CAPACITY),
                                  doc="transitions kept, all allocated")
    batch_size: int = option(16, range=(0, MAX_BATCH_SIZE), doc="replayed transitions per step")
    prioritized: bool = option(True)
    alpha: float = option(0.6, range=(0, None))
    beta: float = option(0.4, range=(0, None))
    storage: str = option("tensor", choices=("tensor", "memmap"))
    storage_dir: str | None = option(None)
    reward_scale: float = option(1.0, range=(0, None), lo_open=True)
    loss_function: str = option("smooth_l1", choices=("smooth_l1", "l2", "l1"))
    dense_reward_weight: float = option(
        0.0, range=(0, None), doc="weight of the dense Q-map regression on a sim's reward map "
                                  "(0: off)")
    augment: bool = option(False, doc="random flips / quarter turns of replayed transitions")
    average_decay: float = option(0.0, range=(0, 1), hi_open=True,
                                  doc="EMA decay of the deployed network copy (0: none)")
    use_action_mask: bool = option(False)
    act_in_eval_mode: bool = option(True)
    precision: str = option("auto", choices=PRECISIONS)
    device: str = option("cpu", kind="device")

    def __post_init__(self) -> None:
        self.device = str(self.device)  # a torch.device, stored as its name
        if self.storage_dir is not None:
            self.storage_dir = os.fspath(self.storage_dir)
        check_fields(self)

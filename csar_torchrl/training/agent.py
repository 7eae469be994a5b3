"""One pixel-wise DQN agent: network, target, actor, loss, optimizer and replay in one place.

One training iteration (paper, Algorithm 1, per agent)::

    batch   = newest transition  +  ``batch_size`` transitions replayed (TD-error prioritised)
    Y       = r * reward_scale + gamma * max_a' Q(s', a'; psi^-) * (1 - terminated)    # TD0
    loss    = Huber(Q(s, a; psi) - Y) at the executed pixel a only   (weighted by IS weights)
    psi    <- optimizer step;  priorities <- |Q - Y|^2;  psi^- <- psi every k steps;  eps anneals
    psi_avg <- decay * psi_avg + (1 - decay) * psi        (optional averaged copy to deploy)

``backward()`` and ``optimizer_step()`` are separate so that consensus can mix parameters between
them (combine-then-adapt) or after the step (adapt-then-combine).
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, set_exploration_type

from csar_torchrl.data import (
    RandomD4,
    ReplayDumpError,
    dump_replay_atomic,
    load_replay_dump,
    make_replay_buffer,
)
from csar_torchrl.modules import (
    InferenceCopy,
    compute_dtype,
    make_policies,
    make_q_actor,
    resolve_precision,
)
from csar_torchrl.objectives import make_dqn_loss, make_target_updater
from csar_torchrl.training.agent_config import AgentConfig
from csar_torchrl.training.checkpoint import CheckpointError

__all__ = ["PixelDQNAgent"]

# config entries that must match between a checkpoint and the agent loading it
_STRUCTURAL = ("num_actions", "optimizer", "target_update", "use_action_mask")


class PixelDQNAgent:
    """A pixel-wise DQN suction agent built from TorchRL parts.

    Args:
        net (nn.Module): the online Q-map network ``(color, depth) -> [*B, 1, H, W]``
            (e.g. :class:`~csar_torchrl.modules.SuctionNet`). The agent trains this very object:
            ``agent.net``, ``agent.loss_module`` and ``agent.optimizer`` read its parameters
            and BatchNorm statistics from the same storage (the loss holds the net's Parameter
            objects and its own tensor objects over the buffers' storage), so a consensus mix,
            which writes into that storage in place, is seen by all of them.

    Keyword Args:
        action_spec (Categorical): ``env.action_spec``, ``Categorical(H*W)``.
        config (AgentConfig): the agent's options (:class:`~csar_torchrl.training.AgentConfig`,
            the ``agent`` yaml section; default: ``AgentConfig()``). :attr:`config` holds it
            with ``precision`` resolved; checkpoints hold its ``dataclasses.asdict``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> from csar_torchrl.modules import SuctionNet
        >>> from csar_torchrl.training import AgentConfig, PixelDQNAgent
        >>> net = SuctionNet("lite", heightmap_size=16)
        >>> agent = PixelDQNAgent(net, action_spec=Categorical(256),
        ...                       config=AgentConfig(batch_size=2))
        >>> obs = dict(color_heightmap=torch.zeros(3, 16, 16, dtype=torch.uint8),
        ...            depth_heightmap=torch.zeros(1, 16, 16))
        >>> td = agent.act(TensorDict(obs))
        >>> done = torch.ones(1, dtype=torch.bool)
        >>> td["next"] = TensorDict(**obs, reward=torch.ones(1), done=done, terminated=done)
        >>> agent.add(td)
        0
        >>> sorted(agent.train_step())
        ['epsilon', 'loss', 'step', 'td_error']
    """

    def __init__(
        self,
        net: nn.Module,
        *,
        action_spec: Categorical,
        config: AgentConfig | None = None,
    ) -> None:
        c = AgentConfig() if config is None else config
        self.device = torch.device(c.device)
        self.precision = resolve_precision(c.precision, self.device)
        self.compute_dtype = compute_dtype(self.precision)
        self.net = net.to(self.device)
        action_spec = action_spec.clone().to(self.device)
        self.greedy_policy, self.policy, self.exploration_module = make_policies(
            self.net,
            action_spec=action_spec,
            eps_init=c.eps_init,
            eps_end=c.eps_end,
            annealing_num_steps=c.annealing_num_steps,
            use_action_mask=c.use_action_mask,
            local_fraction=c.explore_local_fraction,
            local_sigma=c.explore_local_sigma,
        )
        self.loss_module = make_dqn_loss(
            self.greedy_policy, gamma=c.gamma, loss_function=c.loss_function,
            dense_reward_weight=float(c.dense_reward_weight),
        )
        # no buffer tying needed: the consensus mixer writes into the net's storage in
        # place, which the loss's own BatchNorm buffer objects share
        # acting: a frozen eval-mode copy of the net, refreshed whenever the net changed
        self.acting_net: InferenceCopy | None = None
        self._act_greedy, self._act_policy = self.greedy_policy, self.policy
        if c.act_in_eval_mode:
            self.acting_net = InferenceCopy(self.net, dtype=self.compute_dtype)
            self._act_greedy = make_q_actor(self.acting_net, action_spec=action_spec,
                                            use_action_mask=c.use_action_mask)
            self._act_policy = TensorDictSequential(self._act_greedy, self.exploration_module)
        self.target_updater = make_target_updater(
            self.loss_module, kind=c.target_update, every=c.target_update_interval, tau=c.tau
        )
        params = list(self.net.parameters())
        if c.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(
                params, lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay
            )
        else:  # "adam" (AgentConfig refuses any other)
            self.optimizer = torch.optim.Adam(params, lr=c.lr, weight_decay=c.weight_decay)
        self.replay_buffer = make_replay_buffer(
            capacity=c.replay_capacity,
            batch_size=max(c.batch_size, 1),
            prioritized=c.prioritized,
            alpha=c.alpha,
            beta=c.beta,
            storage=c.storage,
            storage_dir=c.storage_dir,
            device=self.device,
        )
        self.batch_size = int(c.batch_size)
        self.reward_scale = float(c.reward_scale)
        side = int(round(int(action_spec.space.n) ** 0.5))
        self._augment = None
        if c.augment:
            if side * side != int(action_spec.space.n):
                raise ValueError(f"augment=True needs a square heightmap; the action spec has "
                                 f"{int(action_spec.space.n)} pixels.")
            self._augment = RandomD4(side, side)
        self.act_in_eval_mode = c.act_in_eval_mode
        self.averaged_net: AveragedModel | None = None
        if c.average_decay > 0:
            self.averaged_net = AveragedModel(
                self.net, multi_avg_fn=get_ema_multi_avg_fn(c.average_decay), use_buffers=True)
            self.averaged_net.eval()
        self.step = 0
        self._newest_index: int | None = None
        self._pending: TensorDictBase | None = None
        self.num_actions = int(action_spec.space.n)
        #: the options the agent was built with, ``precision`` resolved
        self.config = dataclasses.replace(c, precision=self.precision)

    # ------------------------------------------------------------------ acting
    @property
    def epsilon(self) -> float:
        """Current exploration rate."""
        return float(self.exploration_module.eps)

    def act(self, td: TensorDictBase, explore: bool = True) -> TensorDictBase:
        """Writes ``"action"`` (and ``"action_value"``) into ``td``; epsilon-greedy if explore.

        With ``act_in_eval_mode`` the forward runs on :attr:`acting_net` (which first refreshes
        itself if the net changed since its last refresh), under ``torch.inference_mode``.
        """
        kind = ExplorationType.RANDOM if explore else ExplorationType.DETERMINISTIC
        td = td.to(self.device, non_blocking=True)
        if self.acting_net is not None:
            with torch.inference_mode(), set_exploration_type(kind):
                td = (self._act_policy if explore else self._act_greedy)(td)
        else:  # BatchNorm in train mode: the forward updates the net's running statistics
            with torch.inference_mode(), set_exploration_type(kind), self._autocast():
                td = (self.policy if explore else self.greedy_policy)(td)
        # inference tensors cannot be updated in place later (envs, replay): hand out copies
        for key in self.policy.out_keys:
            if key in td.keys(True, True):
                td.set(key, td.get(key).clone())
        return td

    def _autocast(self) -> torch.autocast:
        return torch.autocast(self.device.type, dtype=torch.bfloat16,
                              enabled=self.precision == "bf16")

    # ------------------------------------------------------------------ data
    def add(self, transition: TensorDictBase) -> int:
        """Stores one unbatched transition (with ``"next"``); it is the newest one in training.

        Returns:
            its index in the replay storage.
        """
        if transition.batch_dims != 0:
            raise ValueError(
                f"add() takes one unbatched transition, got batch_size {transition.batch_size}; "
                "call it once per env step (or use agent.replay_buffer.extend for batches)."
            )
        index = self.replay_buffer.add(transition)  # compacted by its transform
        self._newest_index = int(index)
        return self._newest_index

    def _make_batch(self) -> TensorDictBase:
        if self._newest_index is None:
            raise RuntimeError(
                "no transition to train on: call agent.add(transition) before backward()."
            )
        newest = self.replay_buffer[self._newest_index].clone().unsqueeze(0)
        newest["index"] = torch.tensor([self._newest_index], device=newest.device)
        parts = [newest]
        if self.batch_size > 0:
            sample = self.replay_buffer.sample(self.batch_size)
            if "priority_weight" in sample.keys():
                newest["priority_weight"] = torch.ones(1, device=newest.device)
                sample["priority_weight"] = sample["priority_weight"].to(torch.float32)
            parts.append(sample.select(*newest.keys(True, True)))
        batch = torch.cat(parts, 0) if len(parts) > 1 else newest
        if self._augment is not None:
            batch = self._augment(batch)
        if self.reward_scale != 1.0:
            batch["next", "reward"] = batch["next", "reward"].float() * self.reward_scale
            if "reward_map" in batch.keys():
                batch["reward_map"] = batch["reward_map"].float() * self.reward_scale
        return batch

    # ------------------------------------------------------------------ learning
    def backward(self) -> dict[str, float]:
        """Zeroes grads, builds the batch (newest + replayed), computes the loss, backprops."""
        self.optimizer.zero_grad(set_to_none=True)
        self.net.train()
        batch = self._make_batch()
        with self._autocast():  # bf16: online and target forwards in bf16, Q maps float32
            loss = self.loss_module(batch)["loss"]
        loss.backward()  # gradients land in the float32 master parameters
        self._pending = batch
        loss, td_error = loss.detach(), batch["td_error"].mean()
        if self.device.type != "cpu":  # no host sync in the step
            return {"loss": loss, "td_error": td_error}
        return {"loss": float(loss), "td_error": float(td_error)}

    def optimizer_step(self, *, update_target: bool = True) -> None:
        """Optimizer step, priority update, target update, epsilon annealing, step counter.

        Keyword Args:
            update_target: run the target updater now (default). ATC consensus mixes *after*
                the optimizer step, so it passes ``False`` and calls :meth:`update_target`
                after the mix: the target then copies the mixed parameters psi_{t+1}.
        """
        if self._pending is None:
            raise RuntimeError("optimizer_step() without backward(): call backward() first.")
        self.optimizer.step()
        if self.config.prioritized:
            self.replay_buffer.update_tensordict_priority(self._pending)
        self._pending = None
        if update_target:
            self.update_target()
        self.exploration_module.step()
        self.step += 1

    def update_target(self) -> None:
        """The updates that read the step's final parameters psi_{t+1}: one tick of the target
        updater (a hard copy every ``target_update_interval`` ticks, or a soft update) and of
        the averaged copy; :meth:`optimizer_step` calls it unless told not to."""
        self.target_updater.step()
        if self.averaged_net is not None:
            self.averaged_net.update_parameters(self.net)

    def deployed_actor(self) -> Any | None:
        """The greedy policy over the averaged network (a ``QValueActor``, eval mode), or
        ``None`` when ``average_decay`` is 0 (deploy :meth:`act` with ``explore=False`` then).

        The actor shares the averaged network's tensors: it follows later training steps.
        """
        if self.averaged_net is None:
            return None
        spec = Categorical(self.num_actions, device=self.device)
        return make_q_actor(self.averaged_net.module, action_spec=spec,
                            use_action_mask=self.config.use_action_mask).eval()

    def train_step(self) -> dict[str, float]:
        """``backward()`` then ``optimizer_step()``; returns loss, td_error, step, epsilon.

        The values are Python numbers on every device (on an accelerator this waits for the
        step to finish, once, at its end; :meth:`backward` alone does not wait).
        """
        out = self.backward()
        self.optimizer_step()
        out = {k: float(v) for k, v in out.items()}
        out.update(step=self.step, epsilon=self.epsilon)
        return out

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Network, target, optimizer, target-updater counter, epsilon, step counters, config."""
        return {
            "config": self._saved_config(),
            "net": self.net.state_dict(),
            "loss": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "target_updater": self.target_updater.state_dict(),
            "exploration": self.exploration_module.state_dict(),
            "step": self.step,
            "newest_index": -1 if self._newest_index is None else self._newest_index,
            **({} if self.averaged_net is None else {
                "averaged_net": self.averaged_net.module.state_dict(),
                "averaged_count": int(self.averaged_net.n_averaged)}),
        }

    def _saved_config(self) -> dict[str, Any]:
        """:attr:`config` as plain data (``dataclasses.asdict``) and the action count."""
        return {**dataclasses.asdict(self.config), "num_actions": self.num_actions}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Loads :meth:`state_dict` in place (Parameter objects keep their identity).

        Raises:
            CheckpointError: the state comes from an incompatible agent or network.
        """
        if not isinstance(state, dict) or "config" not in state or "net" not in state:
            raise CheckpointError(
                "not a PixelDQNAgent state dict (no 'config'/'net'); pass agent.state_dict() or "
                "the 'agent' entry of a checkpoint."
            )
        mine = self._saved_config()
        diff = {k: (state["config"].get(k), mine[k]) for k in _STRUCTURAL
                if state["config"].get(k) != mine[k]}
        if diff:
            raise CheckpointError(
                f"checkpoint does not match this agent (checkpoint vs agent: {diff}); build the "
                "agent with the checkpoint's configuration."
            )
        try:
            self.net.load_state_dict(state["net"])
            self.loss_module.load_state_dict(state["loss"])
        except (RuntimeError, KeyError) as err:
            raise CheckpointError(
                f"checkpoint network does not match this agent's network: "
                f"{str(err).splitlines()[0]}... ; build the same SuctionNet variant and size."
            ) from err
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_updater.load_state_dict(state["target_updater"])
        self.exploration_module.load_state_dict(state["exploration"])
        if self.averaged_net is not None:
            if "averaged_net" in state:
                self.averaged_net.module.load_state_dict(state["averaged_net"])
                self.averaged_net.n_averaged.fill_(int(state["averaged_count"]))
            else:  # a state saved without an average: the average starts again from here
                self.averaged_net.n_averaged.fill_(0)
        self.step = int(state["step"])
        idx = int(state.get("newest_index", -1))
        self._newest_index = None if idx < 0 else idx
        self._pending = None

    def dump_replay(self, path: str | os.PathLike) -> None:
        """Writes the replay (storage, priorities, writer position) atomically to a folder."""
        dump_replay_atomic(self.replay_buffer, path)

    def load_replay(self, path: str | os.PathLike) -> None:
        """Loads a folder written by :meth:`dump_replay`."""
        if not os.path.isdir(path):
            raise CheckpointError(f"no replay dump at {path}; was it saved with dump_replay()?")
        try:  # pickle-free (never TorchRL's ReplayBuffer.loads, which unpickles prefetch.pkl)
            load_replay_dump(self.replay_buffer, path)
        except ReplayDumpError as err:
            raise CheckpointError(str(err)) from err



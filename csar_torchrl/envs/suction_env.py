"""The suction pick-and-place environment shared by the simulator and the real robot.

:class:`SuctionPickEnv` is a TorchRL :class:`~torchrl.envs.EnvBase` over a
:class:`SuctionBackend`. The env owns everything that must be identical in sim and real: the
specs and keys, action validation, pixel -> world conversion of the action, the reward and the
episode logic. A backend owns the world: it resets the scene, renders heightmaps and executes
one suction pick.

Keys (unbatched env, ``batch_size=[]``):

- ``"color_heightmap"`` uint8 ``[3, H, W]``; ``"depth_heightmap"`` float32 ``[1, H, W]``
  (metres above the table); ``"object_count"`` int64 ``[1]``; ``"suction_success"`` bool
  ``[1]``; optional ``"action_mask"`` bool ``[H*W]`` (cells higher than ``mask_min_height``);
  optional ``"reward_map"`` float32 ``[H, W]`` (``reward_map=True``, simulators only: the
  reward a pick at each cell would earn in the observed scene; privileged, for the loss of
  :class:`~csar_torchrl.objectives.DenseRewardDQNLoss`, never a policy input).
- ``"action"``: ``Categorical(H*W)``, scalar int64, row-major pixel ``i * W + j``. With
  ``action_mask=True`` the spec carries the current mask (``Categorical.update_mask`` on every
  reset and step, as TorchRL's ``ActionMask`` transform does), so ``env.rand_step`` and
  ``env.rollout(n)`` without a policy draw only masked-in pixels. Batched copies
  (``SerialEnv``/``ParallelEnv``) keep their specs in the parent: add TorchRL's stock
  ``ActionMask()`` transform there (``TransformedEnv(ParallelEnv(...), ActionMask())``).
  ``Collector(env, None)`` builds TorchRL's ``RandomPolicy``, which copies the spec once: give
  collectors a mask-aware policy (``make_exploration_module(..., use_action_mask=True)``).
- ``"reward"`` float32 ``[1]``; ``"done"``/``"terminated"``/``"truncated"`` bool ``[1]``.

Episodes: ``terminated`` when fewer than ``empty_threshold`` objects remain in the workspace
(default 1: the workspace is empty); ``truncated`` after ``max_steps`` picks, after
``max_consecutive_failures`` failed picks in a row, or when the backend asks for a reset
(e.g. a protective stop). The next ``reset()`` repositions the objects.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.rewards import RewardFn, make_reward, reward_measure

__all__ = ["Heightmaps", "PickOutcome", "SuctionBackend", "SuctionPickEnv"]


@dataclass
class Heightmaps:
    """One observation: ``color`` uint8 ``[3, H, W]`` and ``depth`` float32 ``[1, H, W]``
    (metres above the table, no NaN)."""

    color: np.ndarray
    depth: np.ndarray


@dataclass
class PickOutcome:
    """What one suction pick did.

    Attributes:
        success: the object was sealed and really rose (``r_s`` in the paper).
        distance: xy distance (metres) from the suction point to the centre of the object that
            was picked; ``None`` when unknown (real robot) or nothing was picked.
        clearance: play (metres) between the cup's rim and the edge of the flat top it sealed
            on (the distance from the suction point to that edge minus the rim radius; can be
            negative); ``None`` when unknown (real robot) or nothing was sealed.
        object_id: backend-specific id of the picked object, or ``None``.
        protective_stop: the robot stopped itself (real robot); the env truncates the episode.
        needs_reset: the backend cannot continue this episode; the env truncates it.
        info: free-form diagnostics (seal check result, physics steps used, ...).
    """

    success: bool
    distance: float | None = None
    clearance: float | None = None
    object_id: int | None = None
    protective_stop: bool = False
    needs_reset: bool = False
    info: dict[str, Any] = field(default_factory=dict)


class SuctionBackend(abc.ABC):
    """The world behind :class:`SuctionPickEnv`: a simulator or a real robot.

    A backend is a plain Python object (no torch). It knows its :attr:`workspace`; the env
    converts the action pixel to a world point with it and the last depth heightmap.

    Implementations: :class:`csar_torchrl.envs.sim.PyBulletBackend` (simulation) and the
    hardware backend in :mod:`csar_torchrl.envs.real`.

    Optional, for simulators only: ``reward_map(reward_fn) -> np.ndarray``, float32 ``[H, W]``,
    the reward a pick at each cell would earn now (ground truth; see
    :meth:`csar_torchrl.envs.sim.PyBulletBackend.reward_map`). :class:`SuctionPickEnv`
    ``(reward_map=True)`` emits it as an observation and refuses a backend without it.

    Optional, for simulated cells only: ``ground_truth() ->``
    :class:`~csar_torchrl.envs.sim.ground_truth.GroundTruth`, the cell's object tops and
    sealable cells (for the ground-truth oracle and the failure split of a frozen evaluation;
    :meth:`csar_torchrl.envs.sim.PyBulletBackend.ground_truth`, and a simulated hardware cell's
    through the hardware backend). A backend without a simulated world has none (or ``None``).
    """

    #: The heightmap grid; ``workspace.shape`` is the observation size.
    workspace: Workspace

    @abc.abstractmethod
    def reset_scene(self) -> None:
        """Reposition the objects for a new episode (random layout in sim; in real, whatever
        brings objects back into the workspace)."""

    @abc.abstractmethod
    def observe(self) -> Heightmaps:
        """Render/capture the current heightmaps."""

    @abc.abstractmethod
    def pick(self, pixel: tuple[int, int], position: np.ndarray) -> PickOutcome:
        """Execute one suction pick.

        Args:
            pixel: the action cell ``(i, j)``.
            position: the world ``[x, y, z]`` of the suction point: the cell centre at the
                height the last depth heightmap shows there.

        The backend moves above ``position``, descends until contact, checks the seal, lifts,
        drops a picked object outside the workspace and returns home.
        """

    @abc.abstractmethod
    def object_count(self) -> int:
        """Number of objects currently inside the workspace."""

    @abc.abstractmethod
    def seed(self, seed: int) -> None:
        """Seed every random choice of the backend (layouts, colours, noise)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (physics client, robot connection)."""


class SuctionPickEnv(EnvBase):
    """UR5 suction pick-and-place over heightmaps, as a TorchRL environment.

    Args:
        backend: the :class:`SuctionBackend` (sim or real) that executes picks.

    Keyword Args:
        reward: ``"graded"`` (sim), ``"binary"`` (real), ``"clearance"`` (sim) or a callable
            ``(success, distance) -> float`` (one whose ``measure`` is ``"clearance"`` gets
            :attr:`PickOutcome.clearance` instead; see :mod:`csar_torchrl.envs.rewards`).
        max_steps: picks per episode before ``truncated`` (``None``: no limit).
        max_consecutive_failures: failed picks in a row before ``truncated`` (``None``: no
            limit).
        empty_threshold: the episode terminates when fewer objects than this remain.
        action_mask: also emit ``"action_mask"`` (cells higher than ``mask_min_height``; all
            ``True`` if none is) and keep the action spec's mask equal to it.
        mask_min_height: height above the table (m) that counts as "object" for the mask.
        reward_map: also emit ``"reward_map"``, the backend's ground-truth reward of a pick at
            every cell of the observed scene (:meth:`SuctionBackend.reward_map`; simulators
            only, a ``ValueError`` for a backend without one).
        device: torch device of the emitted tensors.
        batch_size: ``None`` or ``()``: the env is unbatched (one robot); run several with
            TorchRL's ``SerialEnv``/``ParallelEnv``.
        run_type_checks: ``EnvBase`` option: check every step's output against the specs.
        allow_done_after_reset: ``EnvBase`` option.

    ``EnvBase``'s metaclass options (``spec_locked``, ``auto_reset``, ``policy``, ``compile``)
    work as on any TorchRL env. Note: ``inspect.signature(SuctionPickEnv)`` shows only
    ``(*args, **kwargs)`` (the metaclass's ``__call__``); read ``SuctionPickEnv.__init__``.

    Examples:
        >>> from csar_torchrl.envs import SimUR5Env
        >>> env = SimUR5Env(heightmap_size=32, heightmap_resolution=0.014,
        ...                 camera="orthographic", motion="kinematic", num_objects=3)
        >>> td = env.reset()
        >>> td = env.rand_step(td)
        >>> td["next", "reward"].shape, td["next", "suction_success"].dtype
        (torch.Size([1]), torch.bool)
        >>> env.close()
        >>> masked = SimUR5Env(heightmap_size=32, heightmap_resolution=0.014, action_mask=True,
        ...                    camera="orthographic", motion="kinematic", num_objects=3)
        >>> td = masked.rand_step(masked.reset())
        >>> bool(td["action_mask"][td["action"]])  # random actions land on objects
        True
        >>> masked.close()
    """

    def __init__(
        self,
        backend: SuctionBackend,
        *,
        reward: str | RewardFn = "graded",
        max_steps: int | None = 30,
        max_consecutive_failures: int | None = 10,
        empty_threshold: int = 1,
        action_mask: bool = False,
        mask_min_height: float = 0.005,
        reward_map: bool = False,
        device: torch.device | str | None = "cpu",
        batch_size: Sequence[int] | None = None,
        run_type_checks: bool = False,
        allow_done_after_reset: bool = False,
    ) -> None:
        try:
            if batch_size is not None and tuple(batch_size) != ():
                raise ValueError(
                    f"SuctionPickEnv is unbatched (one robot, batch_size=()), got batch_size="
                    f"{tuple(batch_size)}; run several copies with torchrl.envs.SerialEnv or "
                    "ParallelEnv(num_workers, functools.partial(SimUR5Env, ...))."
                )
            self._init(backend, reward=reward, max_steps=max_steps,
                       max_consecutive_failures=max_consecutive_failures,
                       empty_threshold=empty_threshold, action_mask=action_mask,
                       mask_min_height=mask_min_height, reward_map=reward_map, device=device,
                       run_type_checks=run_type_checks,
                       allow_done_after_reset=allow_done_after_reset)
        except Exception:
            backend.close()  # the env owns its backend: a failed construction releases it
            raise

    def _init(self, backend, *, reward, max_steps, max_consecutive_failures, empty_threshold,
              action_mask, mask_min_height, reward_map, device, run_type_checks,
              allow_done_after_reset) -> None:
        super().__init__(device=device, batch_size=torch.Size([]),
                         run_type_checks=bool(run_type_checks),
                         allow_done_after_reset=bool(allow_done_after_reset))
        for name, value in (
            ("max_steps", max_steps),
            ("max_consecutive_failures", max_consecutive_failures),
        ):
            if value is not None and int(value) < 1:
                raise ValueError(f"{name} must be >= 1 or None (no limit), got {value}.")
        if empty_threshold < 0:
            raise ValueError(f"empty_threshold must be >= 0, got {empty_threshold}.")
        self.backend = backend
        self.workspace = backend.workspace
        self.reward_fn = make_reward(reward)
        self._reward_measure = reward_measure(self.reward_fn)
        self.max_steps = max_steps
        self.max_consecutive_failures = max_consecutive_failures
        self.empty_threshold = int(empty_threshold)
        self.use_action_mask = bool(action_mask)
        self.mask_min_height = float(mask_min_height)
        self.use_reward_map = bool(reward_map)
        if self.use_reward_map and not callable(getattr(backend, "reward_map", None)):
            raise ValueError(
                f"reward_map=True needs a backend that knows the reward of every pick (a "
                f"simulator); {type(backend).__name__} has none. Use reward_map=False."
            )
        self._step_count = 0
        self._failures = 0
        self._last: Heightmaps | None = None
        self.last_outcome: PickOutcome | None = None
        self._make_specs()

    # ------------------------------------------------------------------ specs
    @property
    def heightmap_shape(self) -> tuple[int, int]:
        return self.workspace.shape

    def _make_specs(self) -> None:
        h, w = self.workspace.shape
        dev = self.device
        obs = {
            "color_heightmap": Bounded(
                low=0, high=255, shape=(3, h, w), dtype=torch.uint8, device=dev
            ),
            "depth_heightmap": Bounded(
                low=0.0, high=self.workspace.max_height, shape=(1, h, w), dtype=torch.float32,
                device=dev,
            ),
            "object_count": Unbounded(shape=(1,), dtype=torch.int64, device=dev),
            "suction_success": Categorical(2, shape=(1,), dtype=torch.bool, device=dev),
        }
        if self.use_action_mask:
            obs["action_mask"] = Categorical(2, shape=(h * w,), dtype=torch.bool, device=dev)
        if self.use_reward_map:
            obs["reward_map"] = Unbounded(shape=(h, w), dtype=torch.float32, device=dev)
        self.observation_spec = Composite(obs, shape=())
        self.action_spec = Categorical(h * w, shape=(), dtype=torch.int64, device=dev)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=dev)
        self.full_done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool, device=dev),
            shape=(),
        )

    # ------------------------------------------------------------------ helpers
    def _observation(self, maps: Heightmaps, success: bool) -> dict[str, torch.Tensor]:
        h, w = self.workspace.shape
        if maps.color.shape != (3, h, w) or maps.depth.shape != (1, h, w):
            raise RuntimeError(
                f"Backend returned heightmaps {maps.color.shape} / {maps.depth.shape}, expected "
                f"(3, {h}, {w}) / (1, {h}, {w}); the backend and its workspace disagree."
            )
        dev = self.device
        out = {
            "color_heightmap": torch.as_tensor(
                np.ascontiguousarray(maps.color, dtype=np.uint8), device=dev
            ),
            "depth_heightmap": torch.as_tensor(
                np.nan_to_num(np.ascontiguousarray(maps.depth, dtype=np.float32)), device=dev
            ),
            "object_count": torch.tensor([self.backend.object_count()], dtype=torch.int64,
                                         device=dev),
            "suction_success": torch.tensor([bool(success)], device=dev),
        }
        if self.use_action_mask:
            mask = torch.as_tensor(maps.depth.reshape(-1) > self.mask_min_height, device=dev)
            if not bool(mask.any()):
                mask = torch.ones_like(mask)
            out["action_mask"] = mask
            self.action_spec.update_mask(mask.clone())  # random actions respect the mask too
        if self.use_reward_map:
            out["reward_map"] = torch.as_tensor(
                np.asarray(self.backend.reward_map(self.reward_fn), dtype=np.float32), device=dev)
        return out

    def action_to_position(self, action: int) -> tuple[tuple[int, int], np.ndarray]:
        """Validate a row-major action and return its cell and world suction point (z from the
        last depth heightmap)."""
        if self._last is None:
            raise RuntimeError("Call reset() before step(): there is no heightmap to act on yet.")
        i, j = self.workspace.index_to_pixel(action)
        height = float(self._last.depth[0, i, j])
        return (i, j), self.workspace.pixel_to_world(i, j, height)

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.backend.reset_scene()
        self._step_count = 0
        self._failures = 0
        self.last_outcome = None
        self._last = self.backend.observe()
        obs = self._observation(self._last, False)
        false = torch.zeros(1, dtype=torch.bool, device=self.device)
        return TensorDict(
            {**obs, "done": false, "terminated": false.clone(), "truncated": false.clone()},
            batch_size=(),
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.numel() != 1:
            h, w = self.workspace.shape
            raise ValueError(
                f"Expected one scalar action (the row-major pixel index i * W + j of the "
                f"{h}x{w} heightmap), got shape {tuple(action.shape)}. A Q-map network "
                "([*B, 1, H, W]) inside a plain torchrl QValueActor takes its argmax over the "
                "last image axis only; build the actor with csar_torchrl.modules.make_q_actor("
                "net, action_spec=env.action_spec), which flattens the map to H*W action values "
                "(csar_torchrl.modules.QMapFlatten). One-hot actions: use the Categorical spec."
            )
        if action.is_floating_point() and float(action) != int(action):
            raise ValueError(f"Action must be an integer pixel index, got {float(action)}.")
        pixel, position = self.action_to_position(int(action))
        outcome = self.backend.pick(pixel, position)
        self.last_outcome = outcome
        self._step_count += 1
        self._failures = 0 if outcome.success else self._failures + 1
        measured = outcome.clearance if self._reward_measure == "clearance" else outcome.distance
        reward = self.reward_fn(bool(outcome.success), measured)
        self._last = self.backend.observe()
        obs = self._observation(self._last, outcome.success)
        count = int(obs["object_count"])
        terminated = count < self.empty_threshold
        truncated = (not terminated) and (
            (self.max_steps is not None and self._step_count >= self.max_steps)
            or (
                self.max_consecutive_failures is not None
                and self._failures >= self.max_consecutive_failures
            )
            or outcome.protective_stop
            or outcome.needs_reset
        )
        dev = self.device
        return TensorDict(
            {
                **obs,
                "reward": torch.tensor([reward], dtype=torch.float32, device=dev),
                "done": torch.tensor([terminated or truncated], device=dev),
                "terminated": torch.tensor([terminated], device=dev),
                "truncated": torch.tensor([truncated], device=dev),
            },
            batch_size=(),
            device=dev,
        )

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.backend.seed(int(seed))

    def close(self, *, raise_if_closed: bool = True) -> None:
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.close()
        try:
            super().close(raise_if_closed=raise_if_closed)
        except TypeError:  # older signature
            super().close()

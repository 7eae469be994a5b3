"""Frozen greedy evaluation of a deployed suction policy on held-out scenes.

What the online windowed success of a training run cannot tell (it mixes exploration, learning
and the scenes the agent trained on), this measures: a frozen policy (no exploration, no
learning, BatchNorm in eval mode) picking greedily on scenes it has never seen.

* **Held-out scenes, by construction.** Training seeds every env with
  :func:`~csar_torchrl.training.csar.derive_seed`, whose values are ``< 2**31``; recipes seed with
  small integers. Evaluation scene ``k`` of stream ``s`` has seed
  ``HELDOUT_SEED_BASE + s * HELDOUT_STREAM_SIZE + k`` with ``HELDOUT_SEED_BASE = 2**31``: never a
  training seed (:func:`heldout_scene_seeds`, :func:`is_heldout_seed`).
* **Scenes.** Each scene is ``env.set_seed(seed); env.reset()`` followed by ``picks_per_scene``
  greedy picks (an episode that ends on the way is reset from the scene's own seeded stream), so
  every policy evaluated with the same seeds sees exactly the same starting scenes.
* **Intervals.** Success over all picks with a 95 % Wilson score interval
  (:func:`wilson_interval`), plus the spread over scenes (mean, std, min, max of the per-scene
  success), because picks within one scene are correlated.
* **Retries.** A pick is a *retry* when it chooses a pixel that already failed in the same scene
  since the last success (a failed pick leaves the scene unchanged, so a greedy policy that
  repeats it fails again): ``retry_rate`` = retries / picks, ``retry_share`` = retries / failures.

Baselines evaluated on exactly the same scenes: TorchRL's ``RandomPolicy`` (uniform pixel,
seeded per scene), :class:`~csar_torchrl.modules.DepthHeuristicPolicy` and the ground-truth
:class:`GroundTruthOracle` (simulated cells only).

Nothing here reads run folders or recipe configs: turning a run folder into the deployed greedy
actor (``load_policy``), the evaluation cells of a config, the tables and plots and the hook that
evaluates the agents during training (``FrozenEvalHook``) are the application's,
:mod:`csar_torchrl.experiments.frozen_eval`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type

from csar_torchrl.modules import DepthHeuristicPolicy

__all__ = [
    "HELDOUT_SEED_BASE",
    "HELDOUT_STREAM_SIZE",
    "EvalResult",
    "GroundTruthOracle",
    "PickRecord",
    "act_greedy",
    "cell_ground_truth",
    "evaluate_policy",
    "heldout_scene_seeds",
    "is_heldout_seed",
    "make_baselines",
    "wilson_interval",
]

#: Evaluation scene seeds start here; every training seed is smaller (see the module doc).
HELDOUT_SEED_BASE = 2**31
#: Scenes per held-out stream (streams ``s`` and ``s + 1`` never share a seed).
HELDOUT_STREAM_SIZE = 1_000_000
_Z95 = 1.959963984540054


# ----------------------------------------------------------------------------- statistics
def heldout_scene_seeds(num_scenes: int, *, stream: int = 0) -> list[int]:
    """Seeds of ``num_scenes`` evaluation scenes; disjoint from every training seed.

    Examples:
        >>> seeds = heldout_scene_seeds(3, stream=1)
        >>> seeds[0] - 2**31, all(is_heldout_seed(s) for s in seeds)
        (1000000, True)
    """
    if not 1 <= int(num_scenes) <= HELDOUT_STREAM_SIZE:
        raise ValueError(f"num_scenes must be in [1, {HELDOUT_STREAM_SIZE}], got {num_scenes}.")
    if int(stream) < 0:
        raise ValueError(f"stream must be >= 0, got {stream}.")
    first = HELDOUT_SEED_BASE + int(stream) * HELDOUT_STREAM_SIZE
    return [first + k for k in range(int(num_scenes))]


def is_heldout_seed(seed: int) -> bool:
    """Whether ``seed`` is an evaluation seed (training seeds are all ``< 2**31``)."""
    return int(seed) >= HELDOUT_SEED_BASE


def wilson_interval(successes: int, n: int, *, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default).

    Examples:
        >>> lo, hi = wilson_interval(80, 100)
        >>> round(lo, 4), round(hi, 4)
        (0.7112, 0.8666)
        >>> wilson_interval(0, 10)[0], wilson_interval(10, 10)[1]
        (0.0, 1.0)
    """
    if n <= 0:
        raise ValueError(f"wilson_interval needs n >= 1 trials, got {n}.")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes}.")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the edges
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class PickRecord:
    """One greedy pick: its scene, pixel, outcome and whether it repeated a failed pixel.

    With ``ground_truth=True`` (simulated cells) also whether the pixel's centre lay on an
    object top (``on_object``), on a porous one (``porous``) and whether the cup truly seals
    there (``sealable``).
    """

    scene: int
    seed: int
    pick: int
    pixel: tuple[int, int]
    success: bool
    retry: bool
    on_object: bool | None = None
    sealable: bool | None = None
    porous: bool | None = None


@dataclass
class EvalResult:
    """The picks of one policy in one cell, and their statistics (:meth:`summary`)."""

    records: list[PickRecord] = field(default_factory=list)

    @property
    def num_picks(self) -> int:
        return len(self.records)

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.records)

    @property
    def success_rate(self) -> float:
        return self.successes / max(self.num_picks, 1)

    def per_scene(self) -> dict[int, float]:
        """Scene seed -> success rate in that scene."""
        out: dict[int, list[bool]] = {}
        for r in self.records:
            out.setdefault(r.seed, []).append(r.success)
        return {s: float(np.mean(v)) for s, v in out.items()}

    def summary(self) -> dict[str, Any]:
        """Success, Wilson 95 % interval, per-scene spread, retry rate (JSON-ready)."""
        n, k = self.num_picks, self.successes
        lo, hi = wilson_interval(k, n)
        scenes = np.array(list(self.per_scene().values()))
        retries = sum(r.retry for r in self.records)
        failures = n - k
        truth = {}
        if self.records and self.records[0].sealable is not None:
            failed = [r for r in self.records if not r.success]
            truth = {"failures_off_object": sum(not r.on_object for r in failed),
                     "failures_unsealable_on_object": sum(bool(r.on_object) and not r.sealable
                                                          for r in failed),
                     "failures_sealable": sum(bool(r.sealable) for r in failed),
                     "failures_porous": sum(bool(r.porous) for r in failed)}
        return {
            "success": k / n, "wilson95": [lo, hi], "num_picks": n, "successes": k,
            "num_scenes": int(scenes.size), "scene_mean": float(scenes.mean()),
            "scene_std": float(scenes.std(ddof=1)) if scenes.size > 1 else 0.0,
            "scene_min": float(scenes.min()), "scene_max": float(scenes.max()),
            "retries": retries, "retry_rate": retries / n,
            "retry_share": retries / failures if failures else 0.0, **truth,
        }


# ----------------------------------------------------------------------------- policies
def act_greedy(policy: Any, td: TensorDictBase) -> TensorDictBase:
    """``td`` with ``policy``'s greedy ``"action"``: an agent's ``act(td, explore=False)``, any
    other TensorDict policy under deterministic exploration."""
    if hasattr(policy, "act"):  # a PixelDQNAgent: greedy, BatchNorm in eval mode
        return policy.act(td, explore=False)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(td)


def evaluate_policy(
    policy: Any,
    env: Any,
    *,
    seeds: Sequence[int] | None = None,
    num_scenes: int = 20,
    picks_per_scene: int = 5,
    seed_stream: int = 0,
    ground_truth: bool = False,
    avoid_failed_radius: float = 0,
) -> EvalResult:
    """Frozen greedy picks of ``policy`` on held-out scenes of ``env``.

    Args:
        policy: a TensorDict policy writing ``"action"`` (a TorchRL actor, the heuristic, the
            oracle, ``RandomPolicy``) or an agent with ``act(td, explore=False)``. A
            ``nn.Module`` is put in eval mode for the evaluation and restored after.
        env: a csar_torchrl suction env.

    Keyword Args:
        seeds: scene seeds (default: :func:`heldout_scene_seeds` of ``num_scenes`` and
            ``seed_stream``). Seeds that are not held out are refused.
        num_scenes, picks_per_scene: scenes, and greedy picks in each.
        seed_stream: which held-out stream.
        ground_truth: record for each pick whether its pixel was on an object and truly
            sealable (simulated cells only; the summary then splits the failures into off the
            object / on it but unsealable (an edge, a rim over a step, a porous top, also
            counted apart) / sealable (a seal failure, a protective stop, a heightmap error)).
        avoid_failed_radius: deployment-time failure memory (0: off, the plain greedy
            policy). With ``r > 0``, while the scene is unchanged since a failed pick the policy's
            ``"action_value"`` map is masked within ``r`` cells of every failed pixel (``0.5``:
            the failed pixels alone; ``1``: and their 4 neighbours) and the argmax of the rest
            is picked (a success or a new episode clears the memory). Only
            policies that write ``"action_value"`` (Q actors, agents, the depth heuristic) are
            affected; a retry can then only happen outside the discs.

    Examples:
        >>> from csar_torchrl.envs import SimUR5Env
        >>> from csar_torchrl.modules import DepthHeuristicPolicy
        >>> env = SimUR5Env(heightmap_size=32, heightmap_resolution=0.014,
        ...                 camera="orthographic", motion="kinematic", num_objects=3)
        >>> res = evaluate_policy(DepthHeuristicPolicy(), env, num_scenes=2, picks_per_scene=2)
        >>> res.num_picks, sorted(res.per_scene()) == heldout_scene_seeds(2)
        (4, True)
        >>> env.close()
    """
    # Not env.rollout: per pick this reads the ground truth *before* the step and applies the
    # failure memory, which depends on the previous pick's outcome and on resets inside the
    # scene; rollout hands the policy neither. The step itself is TorchRL's
    # step_and_maybe_reset, the primitive rollout uses, so episode ends are handled the same.
    seeds = heldout_scene_seeds(num_scenes, stream=seed_stream) if seeds is None else list(seeds)
    leaked = [s for s in seeds if not is_heldout_seed(s)]
    if leaked:
        raise ValueError(
            f"evaluation seeds {leaked[:3]} are < 2**31 and may be training seeds; use "
            "heldout_scene_seeds() (or seeds >= HELDOUT_SEED_BASE)."
        )
    if picks_per_scene < 1:
        raise ValueError(f"picks_per_scene must be >= 1, got {picks_per_scene}.")
    module = policy if isinstance(policy, torch.nn.Module) else None
    was_training = module.training if module is not None else False
    if module is not None:
        module.eval()
    w = int(env.observation_spec["depth_heightmap"].shape[-1])
    truth = cell_ground_truth(env) if ground_truth else None
    result = EvalResult()
    try:
        for scene, seed in enumerate(seeds):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)  # a random policy draws the same pixels every time
                env.set_seed(seed)
                td = env.reset()
                failed: set[int] = set()
                for k in range(picks_per_scene):
                    td = act_greedy(policy, td)
                    if avoid_failed_radius > 0 and failed:
                        _avoid(td, failed, w, avoid_failed_radius)
                    action = int(td.get("action"))
                    retry = action in failed
                    i, j = divmod(action, w)
                    flags = {}
                    if truth is not None:
                        tops = truth.top_bodies()  # one ray sweep for both flags
                        flags = {"on_object": bool(tops[i, j] >= 0),
                                 "sealable": bool(truth.sealable()[i, j]),
                                 "porous": bool(truth.on_porous(tops)[i, j])}
                    step, td = env.step_and_maybe_reset(td)
                    nxt = step.get("next")
                    success = bool(nxt.get("suction_success").reshape(-1)[0])
                    result.records.append(PickRecord(scene, int(seed), k, (i, j), success,
                                                     retry, **flags))
                    if success or bool(nxt.get("done").reshape(-1)[0]):
                        failed.clear()  # the scene changed
                    else:
                        failed.add(action)
    finally:
        if module is not None:
            module.train(was_training)
    return result


def _avoid(td: TensorDictBase, failed: set[int], width: int, radius: float) -> None:
    """Re-picks the argmax of ``"action_value"`` outside discs around the failed pixels."""
    if "action_value" not in td.keys():
        return
    values = td.get("action_value").reshape(-1).float().clone()
    n = values.numel()
    ii, jj = torch.div(torch.arange(n), width, rounding_mode="floor"), torch.arange(n) % width
    for a in failed:
        fi, fj = divmod(a, width)
        values[(ii - fi) ** 2 + (jj - fj) ** 2 <= radius * radius] = -torch.inf
    if torch.isfinite(values).any():
        action = td.get("action")
        td.set("action", values.argmax().to(action.dtype).reshape(action.shape))


def cell_ground_truth(env: Any) -> Any:
    """The ground truth of a simulated cell: its backend's optional ``ground_truth()``
    (:class:`~csar_torchrl.envs.sim.ground_truth.GroundTruth`: object tops, sealable cells).

    Raises:
        ValueError: the backend simulates no world (a real robot, a test double).
    """
    backend = getattr(env, "backend", None)
    method = getattr(backend, "ground_truth", None)
    if not callable(method):
        raise ValueError(
            f"the ground truth needs a simulated cell (SimUR5Env or RealUR5Env over "
            f"SimulatedHardware); {type(backend).__name__} has no ground truth."
        )
    return method()


class GroundTruthOracle(TensorDictModuleBase):
    """The most central truly sealable cell, from the simulator's ground truth.

    Reads the simulated world behind ``env`` (a ``SimUR5Env``, or a ``RealUR5Env`` over
    simulated hardware) through :func:`cell_ground_truth`: the cells a cup of the cell's rim
    radius seals on, then the one farthest from any unsealable cell (distance transform). An
    upper bound for any policy on that cell; its failures are the cell's seal failures and
    heightmap errors.

    Args:
        env: the env whose world it reads (the policy then acts on that env only).

    Raises:
        ValueError: ``env`` is not a simulated cell.
    """

    def __init__(self, env: Any) -> None:
        super().__init__()
        self.truth = cell_ground_truth(env)
        self.in_keys = ["depth_heightmap"]
        self.out_keys = ["action"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        index = self.truth.most_central_sealable()
        device = tensordict.get(self.in_keys[0]).device
        tensordict.set(self.out_keys[0], torch.tensor(index, dtype=torch.int64, device=device))
        return tensordict


def make_baselines(names: Sequence[str] = ("random", "heuristic", "oracle")
                   ) -> dict[str, Callable[[Any], Any]]:
    """Policy factories ``env -> policy`` for the named baselines."""
    factories = {
        "random": lambda env: RandomPolicy(env.action_spec),
        "heuristic": lambda env: DepthHeuristicPolicy(),
        "oracle": GroundTruthOracle,
    }
    unknown = [n for n in names if n not in factories]
    if unknown:
        raise ValueError(f"unknown baselines {unknown}; choose from {sorted(factories)}.")
    return {n: factories[n] for n in names}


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

:func:`load_policy` turns a run folder into the deployed greedy actor; :class:`FrozenEvalHook`
evaluates the agents at checkpoints during training (``train(..., eval_hook=...)``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type

from csar_torchrl.training.checkpoint import CheckpointError, load_checkpoint

__all__ = [
    "HELDOUT_SEED_BASE",
    "HELDOUT_STREAM_SIZE",
    "EvalResult",
    "FrozenEvalHook",
    "GroundTruthOracle",
    "PickRecord",
    "evaluate_cells",
    "evaluate_greedy",
    "evaluate_policy",
    "format_table",
    "heldout_scene_seeds",
    "is_heldout_seed",
    "load_final_agent_state",
    "load_policy",
    "make_baselines",
    "make_eval_env",
    "make_eval_hook",
    "plot_eval_table",
    "steps_to_frozen_threshold",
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
    object top (``on_object``) and whether the cup truly seals there (``sealable``).
    """

    scene: int
    seed: int
    pick: int
    pixel: tuple[int, int]
    success: bool
    retry: bool
    on_object: bool | None = None
    sealable: bool | None = None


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
                     "failures_sealable": sum(bool(r.sealable) for r in failed)}
        return {
            "success": k / n, "wilson95": [lo, hi], "num_picks": n, "successes": k,
            "num_scenes": int(scenes.size), "scene_mean": float(scenes.mean()),
            "scene_std": float(scenes.std(ddof=1)) if scenes.size > 1 else 0.0,
            "scene_min": float(scenes.min()), "scene_max": float(scenes.max()),
            "retries": retries, "retry_rate": retries / n,
            "retry_share": retries / failures if failures else 0.0, **truth,
        }


# ----------------------------------------------------------------------------- policies
def _act(policy: Any, td: TensorDictBase) -> TensorDictBase:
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
            object / on it but unsealable (an edge, a rim over a step) / sealable (a seal
            failure, a protective stop, a heightmap error)).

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
    truth = GroundTruthOracle(env) if ground_truth else None
    result = EvalResult()
    try:
        for scene, seed in enumerate(seeds):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)  # a random policy draws the same pixels every time
                env.set_seed(seed)
                td = env.reset()
                failed: set[int] = set()
                for k in range(picks_per_scene):
                    td = _act(policy, td)
                    action = int(td.get("action"))
                    retry = action in failed
                    i, j = divmod(action, w)
                    flags = {}
                    if truth is not None:
                        flags = {"on_object": bool(truth.on_object()[i, j]),
                                 "sealable": bool(truth.sealable()[i, j])}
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


def evaluate_greedy(agent: Any, env: Any, *, num_picks: int, seed: int = 0,
                    picks_per_scene: int = 5) -> list[bool]:
    """Outcomes of ``num_picks`` frozen greedy picks on held-out scenes (stream ``seed``).

    Kept for the novel-objects recipe; :func:`evaluate_policy` gives the statistics.
    """
    scenes = math.ceil(int(num_picks) / picks_per_scene)
    res = evaluate_policy(agent, env, num_scenes=scenes, picks_per_scene=picks_per_scene,
                          seed_stream=int(seed))
    return [r.success for r in res.records[: int(num_picks)]]


class GroundTruthOracle(TensorDictModuleBase):
    """The most central truly sealable cell, from the simulator's ground truth.

    Reads the simulated world behind ``env`` (a ``SimUR5Env``, or a ``RealUR5Env`` over
    simulated hardware): the cells a cup of the cell's rim radius seals on
    (:meth:`~csar_torchrl.envs.sim.world.PyBulletWorld.sealable_cells`), then the one farthest
    from any unsealable cell (distance transform). An upper bound for any policy on that cell;
    its failures are the cell's seal failures and heightmap errors.

    Args:
        env: the env whose world it reads (the policy then acts on that env only).
    """

    def __init__(self, env: Any) -> None:
        super().__init__()
        backend = getattr(env, "backend", None)
        if hasattr(backend, "world"):  # the sim
            self._world, seal = backend.world, backend.seal
        elif hasattr(getattr(backend, "gripper", None), "cell"):  # simulated hardware
            self._world, seal = backend.gripper.cell.world, backend.gripper.cell.seal
        else:
            raise ValueError(
                f"GroundTruthOracle needs a simulated cell (SimUR5Env or RealUR5Env over "
                f"SimulatedHardware); {type(backend).__name__} has no ground truth."
            )
        self._seal = seal
        self._workspace = env.workspace
        self.in_keys = ["depth_heightmap"]
        self.out_keys = ["action"]

    def on_object(self) -> np.ndarray:
        """bool ``[H, W]``: the cells whose centre lies on an object's top now."""
        return self._world.sealable_cells(rim_radius=1e-5, flatness_tolerance=1.0,
                                          rim_points=3, workspace=self._workspace)

    def sealable(self) -> np.ndarray:
        """bool ``[H, W]``: the cells the cell's cup seals on now."""
        return self._world.sealable_cells(
            rim_radius=self._seal.rim_radius, flatness_tolerance=self._seal.flatness_tolerance,
            rim_points=self._seal.rim_points, workspace=self._workspace)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        ok = self.sealable()
        h, w = ok.shape
        if ok.any():
            dist = cv2.distanceTransform(np.pad(ok, 1).astype(np.uint8), cv2.DIST_L2,
                                         cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
            index = int(np.argmax(dist))
        else:
            index = (h // 2) * w + w // 2
        device = tensordict.get(self.in_keys[0]).device
        tensordict.set(self.out_keys[0], torch.tensor(index, dtype=torch.int64, device=device))
        return tensordict


def make_baselines(names: Sequence[str] = ("random", "heuristic", "oracle")
                   ) -> dict[str, Callable[[Any], Any]]:
    """Policy factories ``env -> policy`` for the named baselines."""
    from csar_torchrl.modules import DepthHeuristicPolicy

    factories = {
        "random": lambda env: RandomPolicy(env.action_spec),
        "heuristic": lambda env: DepthHeuristicPolicy(),
        "oracle": GroundTruthOracle,
    }
    unknown = [n for n in names if n not in factories]
    if unknown:
        raise ValueError(f"unknown baselines {unknown}; choose from {sorted(factories)}.")
    return {n: factories[n] for n in names}


# ----------------------------------------------------------------------------- runs
def _run_config(run_dir: Path):
    from omegaconf import OmegaConf

    path = run_dir / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"{run_dir} has no config.yaml; pass a run folder written by a csar_torchrl recipe "
            "(runs/<recipe>/<timestamp>/)."
        )
    return OmegaConf.load(path)


def load_final_agent_state(run_dir: str | os.PathLike, robot: str = "real") -> dict[str, Any]:
    """The final state of the agent that drove ``robot`` in a finished run (``final.pt``)."""
    path = Path(run_dir) / "final.pt"
    state = load_checkpoint(path)
    if robot not in state["names"]:
        raise ValueError(f"run {run_dir} has robots {state['names']}, no {robot!r}; pass a run "
                         "of strategy sim_and_real / sim_to_real / shared_replay.")
    return state["agents"][state["agent_of_env"][state["names"].index(robot)]]


def _agent_state(run_dir: Path, cfg, robot: str, step: int | None) -> dict[str, Any]:
    if step is None:
        return load_final_agent_state(run_dir, robot)
    from csar_torchrl.training.strategies import robot_layout

    folder = run_dir / "checkpoints" / f"step_{int(step):06d}"
    state = load_checkpoint(folder / "state.pt")
    layout = robot_layout(str(cfg.strategy), int(cfg.num_sim))
    if robot not in layout.names:
        raise ValueError(f"run {run_dir} has robots {list(layout.names)}, no {robot!r}.")
    return state["loop"]["agents"][layout.agent_of_env[layout.names.index(robot)]]


def load_policy(
    run_dir: str | os.PathLike, robot: str = "real", *, step: int | None = None,
    device: str | torch.device = "cpu",
) -> TensorDictModuleBase:
    """The deployed greedy policy of ``robot`` in a run folder (a TorchRL ``QValueActor``).

    The net is built from the run's ``config.yaml`` (``net`` section) and loaded from
    ``final.pt`` (or ``checkpoints/step_<step>/state.pt``) with ``torch.load(weights_only=True)``;
    the actor is in eval mode (BatchNorm running statistics) and writes ``"action"`` for a
    TensorDict of heightmaps, on the sim or on a robot.

    Raises:
        CheckpointError: the checkpoint is missing, corrupted or does not fit the config.

    Examples:
        >>> # actor = load_policy("runs/csar/2026-01-01_12-00-00", "real")
        >>> # td = actor(env.reset()); env.step(td)
    """
    from hydra.utils import instantiate

    from csar_torchrl.modules import make_q_actor

    run_dir = Path(run_dir)
    cfg = _run_config(run_dir)
    state = _agent_state(run_dir, cfg, robot, step)
    net = instantiate(cfg.net)
    try:
        net.load_state_dict(state["net"])
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(
            f"the checkpoint of {robot!r} in {run_dir} does not fit the run's net config "
            f"({str(err).splitlines()[0]}); was config.yaml edited after training?"
        ) from err
    net = net.to(device).eval()
    from torchrl.data import Categorical

    n = int(state["config"]["num_actions"])
    actor = make_q_actor(net, action_spec=Categorical(n, device=device),
                         use_action_mask=bool(state["config"].get("use_action_mask", False)))
    return actor.eval()


def make_eval_env(cfg, robot: str, object_set: str, *, seed: int = HELDOUT_SEED_BASE):
    """The eval env of a cell: the run's ``env.sim`` / ``env.real`` with ``object_set``."""
    from omegaconf import OmegaConf

    from csar_torchrl.experiments.experiment import make_env

    kind = "real" if robot == "real" else "sim"
    if kind not in cfg.env:
        raise ValueError(f"the config has no env.{kind} section; cells are 'sim' or 'real'.")
    return make_env(OmegaConf.merge(cfg.env[kind], {"object_set": object_set}), seed)


def evaluate_cells(
    policies: Mapping[str, Any],
    cfg,
    *,
    robots: Sequence[str] = ("sim", "real"),
    object_sets: Sequence[str] = ("cubes", "cylinders", "novel"),
    num_scenes: int = 20,
    picks_per_scene: int = 5,
    seed_stream: int = 0,
    ground_truth: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, dict[str, dict[str, Any]]]:
    """Every policy on every cell ``(robot, object_set)``, on the same held-out scenes.

    Args:
        policies: name -> policy, or name -> factory ``env -> policy`` (a callable that is not
            a policy: a class or function whose first parameter is the env, e.g. the entries of
            :func:`make_baselines`).
        cfg: a recipe config with ``env.sim`` / ``env.real`` sections.

    Returns:
        ``results[policy][f"{robot}/{object_set}"]`` = :meth:`EvalResult.summary`.
    """
    out: dict[str, dict[str, dict[str, Any]]] = {name: {} for name in policies}
    for robot in robots:
        for object_set in object_sets:
            cell = f"{robot}/{object_set}"
            env = make_eval_env(cfg, robot, object_set)
            try:
                for name, pol in policies.items():
                    policy = pol(env) if _is_factory(pol) else pol
                    res = evaluate_policy(policy, env, num_scenes=num_scenes,
                                          picks_per_scene=picks_per_scene,
                                          seed_stream=seed_stream, ground_truth=ground_truth)
                    out[name][cell] = res.summary()
                    if progress is not None:
                        s = out[name][cell]
                        progress(f"{name:<12} {cell:<16} {s['success']:.2f} "
                                 f"[{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}] "
                                 f"retry {s['retry_rate']:.2f}")
            finally:
                env.close()
    return out


def _is_factory(obj: Any) -> bool:
    """Baseline factories are classes/functions of the env, not TensorDict policies."""
    return (isinstance(obj, type) and issubclass(obj, TensorDictModuleBase)) or (
        callable(obj) and not isinstance(obj, (torch.nn.Module, RandomPolicy))
        and not hasattr(obj, "act"))


def format_table(results: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """A markdown table: one row per policy, one column per cell, ``rate [Wilson 95 %]``."""
    cells = list(dict.fromkeys(c for row in results.values() for c in row))
    lines = ["| policy | " + " | ".join(cells) + " |", "|---" * (len(cells) + 1) + "|"]
    for name, row in results.items():
        vals = []
        for c in cells:
            s = row.get(c)
            vals.append("" if s is None else
                        f"{s['success']:.2f} [{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}]")
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- training hook
def steps_to_frozen_threshold(history: Sequence[Mapping[str, Any]], cell: str, *,
                              threshold: float = 0.8) -> int | None:
    """First evaluated step whose frozen success on ``cell`` reaches ``threshold``.

    Examples:
        >>> h = [{"step": 50, "cells": {"real/cubes": {"success": 0.6}}},
        ...      {"step": 100, "cells": {"real/cubes": {"success": 0.85}}}]
        >>> steps_to_frozen_threshold(h, "real/cubes")
        100
    """
    for entry in history:
        s = entry["cells"].get(cell)
        if s is not None and s["success"] >= threshold - 1e-12:
            return int(entry["step"])
    return None


class FrozenEvalHook:
    """Frozen greedy evaluation of training agents every ``every`` steps (and at the end).

    ``train(..., eval_hook=hook)`` calls ``hook(step=..., loop=..., tracker=...)`` after every
    iteration; at evaluation steps the agent of each robot in ``robots`` picks greedily on the
    held-out scenes of every cell of ``object_sets`` (the same scenes at every step), the global
    RNG states are restored afterwards (training is unchanged by evaluating), and scalars
    ``frozen/<robot>/<cell>/success`` are returned for the run's logger. ``run_dir`` then holds
    ``frozen_eval.json`` (every evaluation, the online windowed success at the same steps,
    "steps until the frozen policy reaches the threshold") and ``plots/frozen_vs_online.png``.

    Args:
        cfg: the run config (``env`` sections; ``metrics.threshold``).

    Keyword Args:
        run_dir: the run folder.
        every: evaluation period in training steps.
        total_steps: the run's last step (always evaluated).
        robots: robots whose agents are evaluated (``"real"``, ``"sim0"``, ...).
        cells: ``"real"`` and/or ``"sim"`` (the env kinds evaluated on).
        object_sets: object sets of the eval cells.
        num_scenes, picks_per_scene, seed_stream: as in :func:`evaluate_policy`.
    """

    def __init__(self, cfg, *, run_dir: str | os.PathLike, every: int, total_steps: int,
                 robots: Sequence[str] = ("real",), cells: Sequence[str] = ("real",),
                 object_sets: Sequence[str] = ("cubes",), num_scenes: int = 20,
                 picks_per_scene: int = 5, seed_stream: int = 0) -> None:
        if int(every) < 1:
            raise ValueError(f"frozen evaluation period must be >= 1 step, got {every}.")
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.every, self.total_steps = int(every), int(total_steps)
        self.robots, self.cells = list(robots), list(cells)
        self.object_sets = list(object_sets)
        self.num_scenes, self.picks_per_scene = int(num_scenes), int(picks_per_scene)
        self.seed_stream = int(seed_stream)
        self.threshold = float(cfg.metrics.threshold) if "metrics" in cfg else 0.8
        self.history: dict[str, list[dict[str, Any]]] = {r: [] for r in self.robots}
        self._envs: dict[str, Any] = {}
        old = self.run_dir / "frozen_eval.json"
        if old.is_file():  # a resumed run: keep the evaluations before the resume point
            import json

            prev = json.loads(old.read_text()).get("history", {})
            self.history.update({r: list(prev.get(r, [])) for r in self.robots})

    def _env(self, cell: str):
        if cell not in self._envs:
            robot, object_set = cell.split("/")
            self._envs[cell] = make_eval_env(self.cfg, robot, object_set)
        return self._envs[cell]

    def __call__(self, *, step: int, loop: Any, tracker: Any) -> dict[str, float]:
        if step % self.every and step != self.total_steps:
            return {}
        from csar_torchrl.training.checkpoint import capture_rng_state, restore_rng_state

        rng = capture_rng_state()
        scalars: dict[str, float] = {}
        try:
            for robot in self.robots:
                if robot not in loop.names:
                    raise ValueError(f"frozen_eval.robots has {robot!r}; this run has robots "
                                     f"{loop.names}.")
                agent = loop.agents[loop.agent_of_env[loop.names.index(robot)]]
                entry: dict[str, Any] = {"step": int(step), "online": tracker.rate(robot),
                                         "cells": {}}
                self.history[robot] = [e for e in self.history[robot] if e["step"] < step]
                for kind in self.cells:
                    for object_set in self.object_sets:
                        cell = f"{kind}/{object_set}"
                        res = evaluate_policy(agent, self._env(cell), num_scenes=self.num_scenes,
                                              picks_per_scene=self.picks_per_scene,
                                              seed_stream=self.seed_stream)
                        entry["cells"][cell] = res.summary()
                        scalars[f"frozen/{robot}/{cell}/success"] = res.success_rate
                self.history[robot].append(entry)
        finally:
            restore_rng_state(rng)
        self._write(tracker)
        if step == self.total_steps:
            self.close()
        return scalars

    def summary(self) -> dict[str, Any]:
        """Steps until each robot's frozen policy reaches the threshold, per cell; last rates."""
        out: dict[str, Any] = {"every": self.every, "threshold": self.threshold,
                               "num_picks": self.num_scenes * self.picks_per_scene,
                               "steps_to_threshold": {}, "final": {}}
        for robot, hist in self.history.items():
            cells = list(hist[-1]["cells"]) if hist else []
            out["steps_to_threshold"][robot] = {
                c: steps_to_frozen_threshold(hist, c, threshold=self.threshold) for c in cells}
            out["final"][robot] = {c: hist[-1]["cells"][c]["success"] for c in cells}
        return out

    def _write(self, tracker: Any) -> None:
        from csar_torchrl.experiments.run_dir import write_json

        write_json(self.run_dir / "frozen_eval.json",
                   {**self.summary(), "history": self.history})
        _plot_frozen_vs_online(self.history, {r: tracker.curve(r) for r in self.robots},
                               self.run_dir / "plots" / "frozen_vs_online.png",
                               threshold=self.threshold)

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs = {}


def make_eval_hook(cfg, run_dir: str | os.PathLike) -> FrozenEvalHook | None:
    """The :class:`FrozenEvalHook` of a recipe config's ``frozen_eval`` section, or ``None``
    when the section is missing or ``frozen_eval.every`` is 0 (off)."""
    fe = cfg.get("frozen_eval") if hasattr(cfg, "get") else None
    if not fe or not int(fe.get("every", 0)):
        return None
    return FrozenEvalHook(
        cfg, run_dir=run_dir, every=int(fe.every), total_steps=int(cfg.total_steps),
        robots=list(fe.get("robots", ["real"])), cells=list(fe.get("cells", ["real"])),
        object_sets=list(fe.get("object_sets", ["cubes", "cylinders", "novel"])),
        num_scenes=int(fe.get("num_scenes", 20)), picks_per_scene=int(fe.get("picks_per_scene", 5)),
        seed_stream=int(fe.get("seed_stream", 0)))


def plot_eval_table(table: Mapping[str, Mapping[str, Mapping[str, Any]]],
                    path: str | os.PathLike, *, threshold: float = 0.8) -> Path:
    """Grouped bars of :func:`evaluate_cells`' results (one group per cell) with Wilson bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = list(dict.fromkeys(c for row in table.values() for c in row))
    names = list(table)
    fig, ax = plt.subplots(figsize=(max(8, 1.6 * len(cells)), 4.4), dpi=110)
    width = 0.8 / max(len(names), 1)
    for k, name in enumerate(names):
        rate = np.array([table[name].get(c, {}).get("success", np.nan) for c in cells])
        ci = np.array([table[name].get(c, {}).get("wilson95", [np.nan, np.nan]) for c in cells])
        x = np.arange(len(cells)) + (k - (len(names) - 1) / 2) * width
        ax.bar(x, rate, width, yerr=[rate - ci[:, 0], ci[:, 1] - rate], capsize=2, label=name)
    ax.axhline(threshold, color="k", ls="--", lw=0.8)
    ax.set_xticks(np.arange(len(cells)), cells)
    ax.set(ylabel="frozen greedy success (Wilson 95 %)", ylim=(0, 1.05))
    ax.legend(fontsize=6, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plot_frozen_vs_online(history, curves, path: Path, *, threshold: float) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(history), figsize=(6 * len(history), 3.6), dpi=110,
                             squeeze=False)
    for ax, (robot, hist) in zip(axes[0], history.items(), strict=True):
        y = np.asarray(curves[robot], dtype=float)
        ax.plot(np.arange(1, y.size + 1), y, color="0.5", lw=1.2, label="online windowed")
        cells = list(hist[-1]["cells"]) if hist else []
        for cell in cells:
            steps = [e["step"] for e in hist]
            rate = np.array([e["cells"][cell]["success"] for e in hist])
            ci = np.array([e["cells"][cell]["wilson95"] for e in hist])
            ax.errorbar(steps, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], marker="o",
                        capsize=3, label=f"frozen greedy {cell}")
        ax.axhline(threshold, color="k", ls="--", lw=0.8)
        ax.set(title=robot, xlabel="training step", ylabel="suction success", ylim=(-0.02, 1.02))
        ax.legend(fontsize=7, loc="lower right")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path

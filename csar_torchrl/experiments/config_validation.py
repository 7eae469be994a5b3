"""Recipe configs checked before any work starts: known keys, types, ranges, finiteness.

Every recipe calls :func:`validate_recipe_config` with its name first, so a bad
value fails in a second with a message naming the key, the value and the valid range, instead of
after the sim pre-training (unchecked, ``checkpoint.every=0`` is a ZeroDivisionError at the
first checkpoint, ``reality_gap=nan`` trains on blank observations). Unknown keys (typos) are errors
too, with the closest known key suggested; in a section of keyword arguments (``env.sim``,
``net``, ``agent``) the known keys are the parameters of the class it builds.

Every size, count and seed has an upper bound too (the named constants below, each with why
its number): unchecked, ``seed=2**70`` overflows in ``seed_everything`` after the
pre-training has written its cache, and ``agent.batch_size=10**9`` grows until the machine runs
out of memory. Floats must be finite, booleans real booleans (hydra reads ``maybe`` as a string), a
number given to a string choice is told it must be a string. Checks across keys: the heightmap
is the net's size and big enough for its trunks
(:func:`~csar_torchrl.modules.min_heightmap_size`), and every agent's in-memory replay fits in
``MAX_REPLAY_BYTES``.

:data:`SCHEMAS` holds one schema per recipe (rules from
:mod:`csar_torchrl.experiments.config_rules`), :data:`EXAMPLE_SCHEMAS` one per sota-style
example (``recipes/examples/``), and :func:`validate_recipe_config` checks against them. Every
key of a recipe's or example's own ``config.yaml`` must be in its schema (tests compose every
recipe, example and preset): add a rule here with any new option.

Examples:
    >>> from omegaconf import OmegaConf
    >>> validate_recipe_config("novel_objects", OmegaConf.create({"seeds": [0, 2.5]}))
    Traceback (most recent call last):
    ...
    csar_torchrl.experiments.config_rules.ConfigError: invalid config:
      seeds=[0, 2.5]: item 1 (2.5) must be an integer >= 0 and <= 4294967295, not a float
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from omegaconf import DictConfig

from csar_torchrl.experiments.config_rules import (
    Bool,
    Choice,
    ConfigError,
    Float,
    Int,
    Kwargs,
    ListOf,
    Rule,
    Str,
    _is_number,
    _kind,
    validate_config,
)

__all__ = ["EXAMPLE_SCHEMAS", "SCHEMAS", "ConfigError", "validate_recipe_config"]


# ---------------------------------------------------------------------------- bounds
# Upper bounds of the sizes and counts that scale memory or time: a value past one is a typo
# (an extra 0, a float where an int goes), refused here in a second instead of an overflow,
# a MemoryError or an endless run after the sim pre-training.

#: seeds: numpy's legacy seed range (``np.random.seed`` refuses 2**32 and up, and
#: ``seed_everything`` seeds it with ``seed % 2**32``, so larger seeds would alias smaller ones);
#: ``torch.manual_seed`` overflows past 2**64
SEED_MAX = 2**32 - 1
#: iterations, step budgets and step periods: 3700x the paper's T = 270 real-robot steps, over
#: 11 days at the ~1 s a CPU step takes
MAX_STEPS = 1_000_000
#: transitions in a replay: the prioritized sampler's sum tree holds them all from the start and
#: LazyTensorStorage allocates them at the first add (``MAX_REPLAY_BYTES`` bounds their memory)
MAX_REPLAY_CAPACITY = 1_000_000
#: replayed transitions per step: the recipes replay 2 to 16; each one goes through both trunks
#: with its activations kept for the backward pass, so 512 at 224x224 is already many GB
MAX_BATCH_SIZE = 512
#: heightmap side (pixels): the paper's 224 x ~2.3; replay, activations and Q map grow with its
#: square. The smallest side depends on the net: :func:`csar_torchrl.modules.min_heightmap_size`
MAX_HEIGHTMAP_SIZE = 512
#: simulated agents: each is a PyBullet env, a net and a replay of its own (paper: up to 4)
MAX_NUM_SIM = 64
#: torch threads: more than the cores of any machine here only oversubscribes them
MAX_THREADS = 256
#: objects in a scene: a 0.448 m workspace holds ~80 cubes of 5 cm in one layer
MAX_OBJECTS = 100
#: channel widths of the lite trunks / the refinement: parameters grow with the square
MAX_NET_WIDTH = 256
#: input zoom of the net: activations grow with its square (the paper zooms 2x)
MAX_ZOOM = 4.0
#: camera pixels per side of the simulated camera: 4K (the paper's Kinect: 1280x720)
MAX_CAMERA_SIDE = 4096
#: checkpoints kept: each one dumps every agent's whole replay
MAX_CHECKPOINTS_KEPT = 100
#: frozen-eval scenes per cell and picks per scene (100 x 5 = 500 picks a cell, x cells x sets)
MAX_EVAL_SCENES = 10_000
MAX_PICKS_PER_SCENE = MAX_OBJECTS
#: greedy picks per object set and seed (novel_objects)
MAX_EVAL_PICKS = 100_000
#: consensus rounds per mix (each is one all-reduce over every parameter)
MAX_CONSENSUS_STEPS = 1_000
#: bytes of every agent's replay storage (``storage: tensor``, RAM), estimated as
#: ``agents x replay_capacity x REPLAY_BYTES_PER_PIXEL x heightmap_size**2``; a quarter of a
#: 128 GiB machine
MAX_REPLAY_BYTES = 32 * 2**30
#: bytes a stored transition takes per heightmap pixel: colour (3 x uint8), depth (float32),
#: the action mask and a reward map (float32): ~10 B measured at 32x32 and 64x64, 14 B with
#: ``reward_map``
REPLAY_BYTES_PER_PIXEL = 14
#: CartPole (consensus_cartpole): frames per agent, replay size and batch
MAX_FRAMES = 100_000_000
MAX_CARTPOLE_BATCH = 65_536
#: object sets a frozen evaluation cell can hold
_EVAL_OBJECT_SETS = ("cubes", "cylinders", "novel", "mixed", "unseen")


def _steps(lo: int = 1, *, null: bool = False, doc: str = "") -> Int:
    """A step count or period in ``[lo, MAX_STEPS]``."""
    return Int(lo, MAX_STEPS, null=null, doc=doc)


def _seed(doc: str = "") -> Int:
    return Int(0, SEED_MAX, doc=doc or "numpy's 32-bit seed range")


def _max_seed_stream() -> int:
    """The last held-out stream whose scene seeds (``2**31 + stream * 10**6 + k``, see
    :func:`~csar_torchrl.training.evaluate.heldout_scene_seeds`) all stay <= ``SEED_MAX``."""
    from csar_torchrl.training.evaluate import HELDOUT_SEED_BASE, HELDOUT_STREAM_SIZE

    return (SEED_MAX + 1 - HELDOUT_SEED_BASE) // HELDOUT_STREAM_SIZE - 1


# ---------------------------------------------------------------------------- schemas
_AGENT_RULES = {
    "gamma": Float(0, 1, doc="discount factor"),
    "lr": Float(0, lo_open=True, doc="learning rate"),
    "momentum": Float(0, 1, hi_open=True),
    "weight_decay": Float(0),
    "optimizer": Choice("sgd", "adam"),
    "eps_init": Float(0, 1, doc="initial exploration rate"),
    "eps_end": Float(0, 1, doc="final exploration rate"),
    "annealing_num_steps": _steps(),
    "explore_local_fraction": Float(0, 1, doc="share of the epsilon picks next to the greedy "
                                               "pixel (0: uniform only)"),
    "explore_local_sigma": Float(0, lo_open=True, doc="offset std of a local pick, in pixels"),
    "dense_reward_weight": Float(0, doc="weight of the dense Q-map regression on a sim's "
                                        "reward map (0: off)"),
    "target_update": Choice("hard", "soft"),
    "target_update_interval": _steps(),
    "tau": Float(0, 1, lo_open=True),
    "replay_capacity": Int(1, MAX_REPLAY_CAPACITY, doc="transitions kept, all allocated"),
    "batch_size": Int(0, MAX_BATCH_SIZE, doc="replayed transitions per step"),
    "prioritized": Bool(),
    "alpha": Float(0),
    "beta": Float(0),
    "storage": Choice("tensor", "memmap"),
    "storage_dir": Str(null=True),
    "reward_scale": Float(0, lo_open=True),
    "loss_function": Choice("smooth_l1", "l2", "l1"),
    "augment": Bool(doc="random flips / quarter turns of replayed transitions"),
    "average_decay": Float(0, 1, hi_open=True,
                           doc="EMA decay of the deployed network copy (0: none)"),
    "use_action_mask": Bool(),
    "act_in_eval_mode": Bool(),
    "precision": Choice("fp32", "bf16", "auto"),
    "device": Str(),
}


def agent_kwargs() -> Kwargs:
    """The ``agent`` section: PixelDQNAgent's keyword arguments."""
    from csar_torchrl.training.agent import PixelDQNAgent

    return Kwargs(_AGENT_RULES, target=PixelDQNAgent)


class _ObjectSet(Rule):
    """An object set or a ``+`` composition of sets and shape kinds (envs.objects)."""

    def describe(self) -> str:
        from csar_torchrl.envs.objects import OBJECT_SETS, SHAPE_KINDS

        return (f"one of {', '.join(OBJECT_SETS)}, or sets and shape kinds "
                f"({', '.join(SHAPE_KINDS)}) joined by '+'")

    def accepts(self, value: Any) -> bool:
        from csar_torchrl.envs.objects import parse_object_set

        if not isinstance(value, str):
            return False
        try:
            parse_object_set(value)
        except ValueError:
            return False
        return True

    def problem(self, value: Any) -> str:
        if not isinstance(value, str):
            return f"must be a string ({self.describe()}), not {_kind(value)}"
        return f"must be {self.want()}"


_HEIGHTMAP = dict(lo=8, hi=MAX_HEIGHTMAP_SIZE,
                  doc="pixels; SuctionNet needs >= 8, and more for a coarse trunk")
#: keys SimUR5Env and RealUR5Env share
_COMMON_ENV_RULES = {
    "heightmap_size": Int(**_HEIGHTMAP),
    "heightmap_resolution": Float(0, lo_open=True, doc="metres per pixel"),
    "workspace_size": Float(0, lo_open=True, doc="metres"),
    "table_height": Float(doc="metres"),
    "num_objects": Int(1, MAX_OBJECTS),
    "object_size": Float(0, lo_open=True, doc="metres"),
    "porous_fraction": Float(0, 1, hi_open=True, doc="share of porous objects (never seal)"),
    "max_steps": _steps(null=True, doc="steps per episode"),
    "max_consecutive_failures": _steps(null=True),
    "empty_threshold": Int(0, MAX_OBJECTS, doc="objects left when a scene counts as empty"),
    "action_mask": Bool(),
    "seed": _seed(),
    "device": Str(null=True),
    "run_type_checks": Bool(),
    "allow_done_after_reset": Bool(),
}
_ENV_RULES = {  # SimUR5Env
    **_COMMON_ENV_RULES,
    "footprint_scale": Float(0.5, 3, also=(list, tuple),
                             doc="top enlargement, or [lo, hi] drawn per scene"),
    "reality_gap": Float(0, also=(dict,), doc="RealityGap scale: 0 none, 1 default"),
    "reward_map": Bool(),
    "object_set": _ObjectSet(),
    "camera": Choice("orthographic", "pinhole"),
    "motion": Choice("kinematic", "physics", doc="SimUR5Env's arm motion"),
    "max_motion_steps": _steps(doc="physics steps of one arm move"),
}
_POSITIVE = dict(lo=0, lo_open=True)


def _real_env_kwargs() -> Kwargs:
    """``env.real``: RealUR5Env's keyword arguments, its option groups as sub-sections."""
    from csar_torchrl.envs.real import RealUR5Env
    from csar_torchrl.envs.real.cell import backend_options

    def options(cls: type, rules: dict[str, Rule]) -> Kwargs:
        return Kwargs(rules, target=cls, null=True)

    rules: dict[str, Rule | Kwargs] = {
        **_COMMON_ENV_RULES,
        "reality_gap": Float(0, also=(dict,), doc="RealityGap scale: 0 none, 1 default"),
        "object_set": _ObjectSet(),
        "camera_resolution": ListOf(Int(1, MAX_CAMERA_SIDE), min_len=2, max_len=2,
                                    doc="simulated camera [width, height]"),
        "dry_run": Bool(doc="log arm commands instead of sending them"),
        "calibration": Str(null=True, doc="camera calibration file"),
        "pick": options(backend_options.PickOptions, {
            k: Float(**_POSITIVE, doc="metres" if k != "grip_timeout" else "seconds")
            for k in ("approach_height", "press_depth", "lift_height", "grip_timeout")}),
        "motion": options(backend_options.MotionOptions, {
            "travel_speed": Float(**_POSITIVE, doc="m/s of every travel move"),
            "travel_acceleration": Float(**_POSITIVE, doc="m/s^2 of every move"),
            "descent_speed": Float(**_POSITIVE, doc="m/s down to a surface")}),
        "reset": options(backend_options.ResetOptions, {
            "mode": Choice(*backend_options.RESET_MODES),
            "placement_margin": Float(0, doc="metres"),
            "free_spot_samples": Int(1, 100_000), "bin_pick_attempts": Int(1, 100)}),
        "recovery": options(backend_options.RecoveryOptions, {
            "max_attempts": Int(1, 100), "timeout": Float(**_POSITIVE, doc="seconds")}),
    }
    return Kwargs(rules, closed=(RealUR5Env,))


_NET_RULES = {
    "variant": Choice("paper", "lite"),
    "heightmap_size": Int(**_HEIGHTMAP),
    "zoom": Float(0, MAX_ZOOM, lo_open=True, null=True, doc="input zoom (null: the variant's)"),
    "lite_width": Int(1, MAX_NET_WIDTH),
    "lite_stride": Choice(1, 2, 4, 8, doc="output stride of the lite trunks"),
    "refine_width": Int(0, MAX_NET_WIDTH),
    "trunk_weights": Str(null=True),
    "depth_mean": Float(doc="metres"),
    "depth_std": Float(0, lo_open=True, doc="metres"),
    "channels_last": Bool(),
}
_FRACTION = dict(lo=0, hi=1, lo_open=True)


def _csar_schema() -> dict[str, Any]:
    from csar_torchrl.experiments.run_logger import LOGGER_BACKENDS
    from csar_torchrl.training.runner import RESET_MODES
    from csar_torchrl.training.strategies import STRATEGIES
    from csar_torchrl.training.topology import TOPOLOGIES

    return {
        "seed": _seed(),
        "num_threads": Int(1, MAX_THREADS, doc="torch threads"),
        "strategy": Choice(*STRATEGIES),
        "num_sim": Int(0, MAX_NUM_SIM, doc="simulated agents"),
        "total_steps": _steps(0, doc="CSAR iterations"),
        "parallel_envs": Bool(),
        "env.sim": Kwargs(rules=_ENV_RULES),
        "env.real": _real_env_kwargs(),
        "net": Kwargs(rules=_NET_RULES),
        "agent": agent_kwargs(),
        "real_agent": agent_kwargs(),
        "consensus.topology": Choice(*TOPOLOGIES),
        "consensus.weights": Choice("metropolis", "max_degree"),
        "consensus.center_self_weight": Float(0, 1, lo_open=True, hi_open=True, null=True,
                                              doc="the star centre's (real robot's) own weight"),
        "consensus.order": Choice("cta", "atc"),
        "consensus.include_buffers": Bool(),
        "consensus.every": _steps(doc="mix every k iterations"),
        "pretrain.level": Float(**_FRACTION, null=True, doc="sim success to pre-train to"),
        "pretrain.levels": ListOf(Float(**_FRACTION)),
        "pretrain.max_steps": _steps(),
        "pretrain.window": _steps(null=True, doc="picks the pre-training level is measured over"),
        "pretrain.seed": _seed(),
        "pretrain.level_measure": Choice("online", "frozen", doc="windowed online success, or "
                                         "frozen greedy success on held-out sim scenes"),
        "pretrain.frozen.every": _steps(doc="steps between two frozen level measurements"),
        "pretrain.frozen.object_set": Choice(*_EVAL_OBJECT_SETS),
        "pretrain.frozen.num_scenes": Int(1, MAX_EVAL_SCENES),
        "pretrain.frozen.picks_per_scene": Int(1, MAX_PICKS_PER_SCENE),
        "pretrain.frozen.seed_stream": Int(0, _max_seed_stream(),
                                           doc="held-out scene seeds stay below 2**32"),
        "pretrain.agent": agent_kwargs(),
        "pretrain.env_sim": Kwargs(rules=_ENV_RULES),
        "pretrain.net": Kwargs(rules=_NET_RULES, target="csar_torchrl.modules.SuctionNet"),
        "pretrain.cache_dir": Str(),
        "metrics.window": _steps(doc="attempts in the windowed success"),
        "metrics.threshold": Float(**_FRACTION, doc="steps-to-threshold level"),
        "checkpoint.every": _steps(doc="checkpoint and deterministic env reset period, steps"),
        "checkpoint.keep": Int(1, MAX_CHECKPOINTS_KEPT),
        "checkpoint.reset_envs": Choice(*RESET_MODES),
        "checkpoint.clean_on_finish": Bool(),
        "logger.backend": Choice(*LOGGER_BACKENDS),
        "logger.exp_name": Str(),
        "logger.project_name": Str(null=True, doc="W&B project"),
        "logger.group_name": Str(null=True, doc="W&B group"),
        "logger.mode": Choice("online", "offline", "disabled", doc="W&B mode"),
        "runs_root": Str(),
        "run_dir": Str(null=True),
        "resume": Bool(),
        "resume_allow_changes": ListOf(Str(), doc="keys that may differ on resume"),
        "callbacks": ListOf(_HydraNode(), doc="runner ops, see csar_torchrl.training.runner"),
        "overwrite": Bool(doc="start over in a run_dir that holds a run"),
        "progress": Bool(),
        # frozen greedy evaluation during training (experiments/frozen_eval.py, docs/evaluation.md)
        "frozen_eval.every": _steps(0, doc="evaluation period, steps (0: off)"),
        "frozen_eval.robots": ListOf(Str()),
        "frozen_eval.cells": ListOf(Choice("sim", "real")),
        "frozen_eval.object_sets": ListOf(Choice(*_EVAL_OBJECT_SETS)),
        "frozen_eval.final_object_sets": ListOf(Choice(*_EVAL_OBJECT_SETS),
                                                doc="evaluated at the last step only"),
        "frozen_eval.at_start": Bool(doc="also evaluate the start, at step 0"),
        "frozen_eval.keep_policies": Bool(doc="keep each evaluated policy (policies/)"),
        "frozen_eval.num_scenes": Int(1, MAX_EVAL_SCENES),
        "frozen_eval.picks_per_scene": Int(1, MAX_PICKS_PER_SCENE),
        "frozen_eval.seed_stream": Int(0, _max_seed_stream(), doc="held-out scene seeds stay "
                                                                  "below 2**32"),
    }


def _csar_checks(cfg: Mapping[str, Any]) -> str | None:
    if cfg.get("strategy") in ("sim_and_real", "shared_replay") and cfg.get("num_sim") == 0:
        return (f"num_sim=0: strategy {cfg['strategy']} needs num_sim >= 1 (sim agents next to "
                "the real one); use strategy=sim_to_real for the real robot alone")
    consensus = cfg.get("consensus") or {}
    if consensus.get("center_self_weight") is not None and consensus.get("topology") != "star":
        return (f"consensus.center_self_weight={consensus['center_self_weight']} is the star "
                f"centre's weight, and topology {consensus.get('topology')!r} has no centre; "
                "set consensus.topology=star or consensus.center_self_weight=null")
    return None


# ---------------------------------------------------------------------------- across keys
def _merged(base: Mapping[str, Any] | None, overrides: Mapping[str, Any] | None,
            ) -> dict[str, Any]:
    """``base`` with ``overrides`` (a null override removes the key, as in pre-training)."""
    out = dict(base or {})
    for key, value in dict(overrides or {}).items():
        if value is None:
            out.pop(key, None)
        else:
            out[key] = value
    return out


def _net_fits(net: Mapping[str, Any], side: Any, key: str, net_key: str = "net") -> str | None:
    """``side`` (the heightmap side at ``key``) is big enough for the trunks of ``net`` (the
    section at ``net_key``)."""
    from csar_torchrl.modules import min_heightmap_size

    if not isinstance(side, int):
        return None
    variant = net.get("variant", "paper")
    least = min_heightmap_size(variant, lite_stride=net.get("lite_stride", 4),
                               zoom=net.get("zoom"))
    if side >= least:
        return None
    shape = "paper net (stride 32" if variant == "paper" else \
        f"lite net (stride {net.get('lite_stride', 4)}"
    zoom = net.get("zoom")
    shape += f", zoom {zoom})" if zoom is not None else ")"
    return (f"{key}={side}: the {shape} needs a heightmap of at least {least} pixels (its "
            f"coarse Q map has 2x2 cells from there); set {key}>={least}"
            + (f" or a smaller {net_key}.lite_stride" if variant == "lite" else ""))


def _heightmap_checks(cfg: Mapping[str, Any]) -> str | None:
    """csar: the envs' heightmaps are the net's size, big enough for its trunks (CSAR's net and
    the pre-training's, with ``pretrain.net``)."""
    net = dict(cfg.get("net") or {})
    side = net.get("heightmap_size")
    for name in ("sim", "real"):
        env_side = ((cfg.get("env") or {}).get(name) or {}).get("heightmap_size")
        if isinstance(env_side, int) and isinstance(side, int) and env_side != side:
            return (f"env.{name}.heightmap_size={env_side}: the net is built for "
                    f"net.heightmap_size={side}; set both to one size (the env's default "
                    "interpolates ${net.heightmap_size})")
    pre_net = _merged(net, (cfg.get("pretrain") or {}).get("net"))
    return (_net_fits(net, side, "net.heightmap_size")
            or _net_fits(pre_net, pre_net.get("heightmap_size"), "net.heightmap_size",
                         "pretrain.net"))


def _replay_bytes(agents: Mapping[str, Any], count: int, side: Any) -> int:
    """Estimated RAM of ``count`` replays of ``agents``' kind (0: on disk, or no size)."""
    cap = agents.get("replay_capacity", 10_000)
    if agents.get("storage", "tensor") != "tensor" or not isinstance(side, int) \
            or not isinstance(cap, int):
        return 0
    return count * cap * REPLAY_BYTES_PER_PIXEL * side * side


def _replay_message(key: str, cap: int, count: int, side: int, nbytes: int) -> str:
    return (f"{key}={cap}: {count} replay(s) of {cap} transitions at {side}x{side} need "
            f"~{nbytes / 2**30:.1f} GiB of RAM (~{REPLAY_BYTES_PER_PIXEL} B a heightmap pixel "
            f"and transition; limit {MAX_REPLAY_BYTES // 2**30} GiB); lower {key}, use a "
            "smaller heightmap, or set agent.storage=memmap to keep the replays on disk")


def _replay_memory(cfg: Mapping[str, Any]) -> str | None:
    """csar: every agent's replay (``num_sim`` sims and the real robot's) fits in RAM, and so
    does the pre-training's."""
    side = (cfg.get("net") or {}).get("heightmap_size")
    agent = dict(cfg.get("agent") or {})
    real = _merged(agent, cfg.get("real_agent"))
    pre = _merged(agent, (cfg.get("pretrain") or {}).get("agent"))
    sims = cfg.get("num_sim") if isinstance(cfg.get("num_sim"), int) else 0
    nbytes = _replay_bytes(agent, sims, side) + _replay_bytes(real, 1, side)
    if nbytes > MAX_REPLAY_BYTES:
        return _replay_message("agent.replay_capacity", agent.get("replay_capacity", 10_000),
                               sims + 1, side, nbytes)
    nbytes = _replay_bytes(pre, 1, side)
    if nbytes > MAX_REPLAY_BYTES:
        return _replay_message("pretrain.agent.replay_capacity", pre.get("replay_capacity"),
                               1, side, nbytes)
    return None


def _one_agent_checks(env_key: str) -> Callable[[Mapping[str, Any]], str | None]:
    """pretrain_sim / csar_distributed: one agent a process, its net on ``env_key``'s side."""
    def check(cfg: Mapping[str, Any]) -> str | None:
        section: Any = cfg
        for part in env_key.split("."):
            section = (section or {}).get(part) if isinstance(section, Mapping) else None
        side = (section or {}).get("heightmap_size") if isinstance(section, Mapping) else None
        net, agent = dict(cfg.get("net") or {}), dict(cfg.get("agent") or {})
        side = net.get("heightmap_size", side)
        key = "net.heightmap_size" if "heightmap_size" in net else f"{env_key}.heightmap_size"
        bad = _net_fits(net, side, key)
        nbytes = _replay_bytes(agent, 1, side)
        if not bad and nbytes > MAX_REPLAY_BYTES:
            bad = _replay_message("agent.replay_capacity", agent.get("replay_capacity"), 1,
                                  side, nbytes)
        return bad
    return check


class _HydraNode(Rule):
    """A hydra node to instantiate: a mapping with a dotted ``_target_``."""

    def describe(self) -> str:
        return "a mapping with a _target_ (dotted path of a class or function)"

    def accepts(self, value: Any) -> bool:
        return isinstance(value, Mapping) and isinstance(value.get("_target_"), str)


def _distributed_schema() -> dict[str, Any]:
    s = _csar_schema()
    for key in ("strategy", "num_sim", "parallel_envs", "progress", "overwrite",
                "checkpoint.clean_on_finish", "resume_allow_changes"):
        s.pop(key)
    s.update({
        "real_rank": Int(0, MAX_NUM_SIM, null=True), "real_host": Str(null=True),
        "device": Str(),
        "launch.nproc": Int(1, MAX_NUM_SIM + 1, null=True,
                            doc="ranks started on 127.0.0.1 by this command"),
        "dist.backend": Choice("auto", "gloo", "nccl"),
        "dist.timeout_s": Float(0, lo_open=True), "dist.init_timeout_s": Float(0, lo_open=True),
        "dist.master_addr": Str(null=True), "dist.master_port": Int(1, 65535, null=True),
        "dist.interface": Str(null=True), "dist.degraded": Bool(),
        "dist.degraded_grace_s": Float(0), "dist.allow_exposed_store": Bool(),
        "consensus.steps": Int(1, MAX_CONSENSUS_STEPS), "metrics.disagreement_every": _steps(0),
        "checkpoint.keep": Int(2, MAX_CHECKPOINTS_KEPT,
                               doc="distributed ranks may be one checkpoint apart"),
        "log_every": _steps(),
    })
    return s


def _pretrain_sim_schema() -> dict[str, Any]:
    from csar_torchrl.modules import SuctionNet

    return {
        "seed": _seed(), "device": Str(), "num_threads": Int(1, MAX_THREADS),
        "run_dir": Str(null=True),
        "resume": Bool(), "overwrite": Bool(),
        "resume_allow_changes": ListOf(Str()),
        "env": Kwargs(rules={**_ENV_RULES,
                             "object_set": Choice("cubes", "cylinders", "novel", "unseen"),
                             "reward": Choice("graded", "binary", "clearance")},
                      target="csar_torchrl.envs.SimUR5Env"),
        "net": Kwargs(rules=_NET_RULES, target=SuctionNet),
        "agent": agent_kwargs(),
        "train.max_steps": _steps(), "train.success_target": Float(**_FRACTION),
        "train.success_window": _steps(), "train.checkpoint_every": _steps(),
        "logger.backend": Choice("csv", "tensorboard"),
    }


def _study_common() -> dict[str, Any]:
    return {"seeds": ListOf(_seed(), min_len=1), "csar_preset": Str(),
            "csar_overrides": ListOf(Str()), "out_dir": Str()}


class _Schemas(dict):
    """Recipe name -> schema, each built on first use (its rules import the library's classes)."""

    def __init__(self, builders: Mapping[str, Callable[[], dict[str, Any]]]) -> None:
        super().__init__()
        self._builders = dict(builders)

    def __missing__(self, name: str) -> dict[str, Any]:
        self[name] = self._builders[name]()
        return self[name]

    def names(self) -> list[str]:
        """Every recipe that has a schema."""
        return sorted(self._builders)


SCHEMAS = _Schemas({
    "csar": _csar_schema,
    "csar_distributed": _distributed_schema,
    "pretrain_sim": _pretrain_sim_schema,
    "novel_objects": lambda: {**_study_common(), "train_run": Str(null=True),
                              "object_sets": ListOf(Str(), min_len=1), "object_set_key": Str(),
                              "eval_env": Choice("real", "sim", "auto"),
                              "num_picks": Int(1, MAX_EVAL_PICKS),
                              "num_threads": Int(1, MAX_THREADS)},
    "consensus_cartpole": lambda: {
        "seed": _seed(), "env.env_name": Str(), "agents.num_agents": Int(1, MAX_NUM_SIM),
        "model.num_cells": ListOf(Int(1, 4096)),
        "collector.frames_per_batch": Int(1, MAX_FRAMES),
        "collector.total_frames": Int(1, MAX_FRAMES),
        "collector.init_random_frames": Int(0, MAX_FRAMES), "collector.eps_start": Float(0, 1),
        "collector.eps_end": Float(0, 1), "collector.annealing_frames": Int(1, MAX_FRAMES),
        "buffer.buffer_size": Int(1, MAX_FRAMES),
        "buffer.batch_size": Int(1, MAX_CARTPOLE_BATCH),
        "optim.lr": Float(0, lo_open=True), "loss.gamma": Float(0, 1),
        "loss.hard_update_freq": Int(1, MAX_FRAMES), "loss.num_updates": Int(1, 1_000),
        "consensus.enabled": Bool(), "consensus.topology": Choice("complete", "ring", "star",
                                                                 "line"),
        "consensus.order": Choice("cta", "atc"), "consensus.every": Int(1, MAX_FRAMES),
        "consensus.steps": Int(1, MAX_CONSENSUS_STEPS),
        "logger.log_interval": Int(1, MAX_FRAMES), "eval.num_episodes": Int(1, 10_000),
    },
})


# ---------------------------------------------------------------------------- examples
# The TorchRL sota-style examples (recipes/examples/<name>/<name>.py, config.yaml there). Their
# ``env`` / ``net`` sections are SimUR5Env / SuctionNet keyword arguments like the recipes', less
# the keys the example sets itself (:data:`_EXAMPLE_OWN_KEYS`).


class _Device(Rule):
    """A torch device string (``cpu``, ``cuda``, ``cuda:1``, ``mps``); ``null`` when allowed."""

    def describe(self) -> str:
        return "a torch device (cpu, cuda, cuda:0, mps, ...)"

    def accepts(self, value: Any) -> bool:
        import torch

        if not isinstance(value, str):
            return False
        try:
            torch.device(value)
        except (RuntimeError, ValueError):
            return False
        return True

    def problem(self, value: Any) -> str:
        if not isinstance(value, str):
            return f"must be {self.want()}, not {_kind(value)}"
        return f"must be {self.want()}"


#: section -> key -> what sets it in the examples (a value there would be passed twice)
_EXAMPLE_OWN_KEYS = {
    "env": {"seed": "the top-level seed (env k: seed + k)", "device": "the top-level device"},
    "net": {"heightmap_size": "env.heightmap_size"},
}


def _example_common() -> dict[str, Any]:
    """Keys both examples share (their ``config.yaml`` top level and sections)."""
    return {
        "seed": _seed(), "num_threads": Int(1, MAX_THREADS, doc="torch threads"),
        "run_dir": Str(null=True), "progress": Bool(doc="tqdm progress bar"),
        "device": _Device(null=True, doc="null: torchrl's get_available_device()"),
        "env": Kwargs(rules={**_ENV_RULES, "reward": Choice("graded", "binary", "clearance")},
                      target="csar_torchrl.envs.SimUR5Env"),
        "net": Kwargs(rules=_NET_RULES, target="csar_torchrl.modules.SuctionNet"),
        "collector.total_frames": _steps(doc="frames (picks) to collect"),
        "collector.frames_per_batch": _steps(),
        "collector.eps_start": Float(0, 1, doc="initial exploration rate"),
        "collector.eps_end": Float(0, 1, doc="final exploration rate"),
        "collector.annealing_frames": _steps(),
        "buffer.buffer_size": Int(1, MAX_REPLAY_CAPACITY, doc="replay elements, all allocated"),
        "buffer.batch_size": Int(1, MAX_BATCH_SIZE, doc="replayed elements per optimizer step"),
        "optim.lr": Float(0, lo_open=True, doc="learning rate"),
        "optim.momentum": Float(0, 1, hi_open=True),
        "optim.max_grad_norm": Float(0, lo_open=True),
        "loss.gamma": Float(0, 1, doc="discount factor"),
        "loss.loss_function": Choice("smooth_l1", "l2", "l1"),
        "loss.reward_scale": Float(0, lo_open=True),
        "loss.hard_update_every": _steps(doc="target copy after every k optimizer steps "
                                         "(= TorchRL HardUpdate's interval k - 1)"),
        "loss.num_updates": Int(1, 1_000, doc="optimizer steps per collected batch"),
        "logger.backend": Choice("csv", "tensorboard", "wandb", null=True),
        "logger.exp_name": Str(),
        "logger.project_name": Str(null=True, doc="W&B project"),
        "logger.group_name": Str(null=True, doc="W&B group"),
        "logger.mode": Choice("online", "offline", "disabled", doc="W&B mode"),
        "logger.log_interval": _steps(doc="frames between logs"),
    }


def _dqn_suction_schema() -> dict[str, Any]:
    return {
        **_example_common(),
        "collector.init_random_frames": _steps(0),
        "buffer.prioritized": Bool(),
        "optim.optimizer": Choice("sgd", "adam"),
        "logger.test_interval": _steps(doc="frames between greedy evaluations"),
        "logger.num_test_episodes": Int(1, MAX_EVAL_SCENES),
        "logger.success_window": _steps(doc="picks in the windowed training success"),
    }


def _csar_trainer_schema() -> dict[str, Any]:
    from csar_torchrl.training.topology import TOPOLOGIES

    return {
        **_example_common(),
        "agents.num_agents": Int(1, MAX_NUM_SIM, doc="simulated UR5s, one agent each"),
        "agents.parallel_envs": Bool(),
        "consensus.topology": Choice(*TOPOLOGIES, doc="a Topology constructor"),
        "consensus.order": Choice("cta", "atc"),
        "consensus.every": _steps(doc="mix every k optimizer steps"),
    }


def _example_checks(cfg: Mapping[str, Any]) -> str | None:
    """Both examples: no key the example sets itself, epsilon anneals down, the heightmap fits
    the net, and every agent's replay fits in RAM."""
    for section, keys in _EXAMPLE_OWN_KEYS.items():
        for key, owner in keys.items():
            if key in (cfg.get(section) or {}):
                return (f"{section}.{key}: set by the example from {owner}; remove it "
                        f"(~{section}.{key})")
    collector = cfg.get("collector") or {}
    start, end = collector.get("eps_start"), collector.get("eps_end")
    if _is_number(start) and _is_number(end) and end > start:
        return (f"collector.eps_end={end}: epsilon anneals from collector.eps_start={start} "
                "down to it; set collector.eps_end <= collector.eps_start")
    env, net = dict(cfg.get("env") or {}), dict(cfg.get("net") or {})
    side = env.get("heightmap_size", 224)
    bad = _net_fits(net, side, "env.heightmap_size")
    if bad:
        return bad
    agents = (cfg.get("agents") or {}).get("num_agents", 1)
    cap = (cfg.get("buffer") or {}).get("buffer_size")
    nbytes = _replay_bytes({"replay_capacity": cap}, agents if isinstance(agents, int) else 1,
                           side)
    if nbytes > MAX_REPLAY_BYTES:
        return (f"buffer.buffer_size={cap}: {agents} agent(s) x {cap} transitions at "
                f"{side}x{side} need ~{nbytes / 2**30:.1f} GiB of RAM (limit "
                f"{MAX_REPLAY_BYTES // 2**30} GiB); lower it or env.heightmap_size")
    return None


#: example name -> schema (recipes/examples/<name>/config.yaml); checked like the recipes'
EXAMPLE_SCHEMAS = _Schemas({"dqn_suction": _dqn_suction_schema,
                            "csar_trainer": _csar_trainer_schema})
CHECKS: dict[str, tuple[Callable[[Mapping[str, Any]], str | None], ...]] = {
    "dqn_suction": (_example_checks,),
    "csar_trainer": (_example_checks,),
    "csar": (_csar_checks, _heightmap_checks, _replay_memory),
    "csar_distributed": (_heightmap_checks, _one_agent_checks("env.sim")),
    "pretrain_sim": (_one_agent_checks("env"),),
}


def validate_recipe_config(recipe: str, cfg: Mapping[str, Any] | DictConfig) -> None:
    """Validates ``cfg`` against the schema of ``recipe`` (``"csar"``, ``"pretrain_sim"``, ...)
    or of a sota-style example (``"dqn_suction"``, ``"csar_trainer"``: :data:`EXAMPLE_SCHEMAS`).

    Raises:
        ConfigError: listing each unknown key / bad value with the valid range.
    """
    if recipe in SCHEMAS.names():
        schema = SCHEMAS[recipe]
    elif recipe in EXAMPLE_SCHEMAS.names():
        schema = EXAMPLE_SCHEMAS[recipe]
    else:
        raise ValueError(f"no config schema for recipe {recipe!r}; known: "
                         f"{SCHEMAS.names() + EXAMPLE_SCHEMAS.names()}.")
    validate_config(cfg, schema, checks=CHECKS.get(recipe, ()))

"""Recipe configs checked before any work starts: known keys, types, ranges, finiteness.

Every recipe calls :func:`validate_recipe_config` with its name first, so a bad
value fails in a second with a message naming the key, the value and the valid range, instead of
after the sim pre-training (``checkpoint.every=0`` used to be a ZeroDivisionError at the first
checkpoint, ``reality_gap=nan`` trained on blank observations). Unknown keys (typos) are errors
too, with the closest known key suggested; in a section of keyword arguments (``env.sim``,
``net``, ``agent``) the known keys are the parameters of the class it builds.

:data:`SCHEMAS` holds one schema per recipe (rules from
:mod:`csar_torchrl.experiments.config_rules`)
and :func:`validate_recipe_config` checks against it. Every key of a recipe's own
``config.yaml`` must be in its schema (a test composes every recipe and preset): add a rule here
with any new option.

Examples:
    >>> from omegaconf import OmegaConf
    >>> validate_recipe_config("novel_objects", OmegaConf.create({"seeds": [0, 2.5]}))
    Traceback (most recent call last):
    ...
    csar_torchrl.experiments.config_rules.ConfigError: invalid config:
      seeds=[0, 2.5]: item 1 (2.5) must be an integer >= 0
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
    validate_config,
)

__all__ = ["SCHEMAS", "ConfigError", "validate_recipe_config"]


# ---------------------------------------------------------------------------- schemas
_AGENT_RULES = {
    "gamma": Float(0, 1, doc="discount factor"),
    "lr": Float(0, lo_open=True, doc="learning rate"),
    "momentum": Float(0, 1, hi_open=True),
    "weight_decay": Float(0),
    "optimizer": Choice("sgd", "adam"),
    "eps_init": Float(0, 1, doc="initial exploration rate"),
    "eps_end": Float(0, 1, doc="final exploration rate"),
    "annealing_num_steps": Int(1),
    "explore_local_fraction": Float(0, 1, doc="share of the epsilon picks next to the greedy "
                                               "pixel (0: uniform only)"),
    "explore_local_sigma": Float(0, lo_open=True, doc="offset std of a local pick, in pixels"),
    "dense_reward_weight": Float(0, doc="weight of the dense Q-map regression on a sim's "
                                        "reward map (0: off)"),
    "target_update": Choice("hard", "soft"),
    "target_update_interval": Int(1),
    "tau": Float(0, 1, lo_open=True),
    "replay_capacity": Int(1),
    "batch_size": Int(0, doc="replayed transitions per step"),
    "prioritized": Bool(),
    "alpha": Float(0),
    "beta": Float(0),
    "storage": Choice("tensor", "memmap"),
    "reward_scale": Float(0, lo_open=True),
    "loss_function": Choice("smooth_l1", "l2", "l1"),
    "augment": Bool(doc="random flips / quarter turns of replayed transitions"),
    "average_decay": Float(0, 1, hi_open=True,
                           doc="EMA decay of the deployed network copy (0: none)"),
    "use_action_mask": Bool(),
    "act_in_eval_mode": Bool(),
    "precision": Choice("fp32", "bf16", "auto"),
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

        try:
            parse_object_set(value)
        except ValueError:
            return False
        return True


_ENV_RULES = {
    "heightmap_size": Int(1),
    "heightmap_resolution": Float(0, lo_open=True, doc="metres per pixel"),
    "num_objects": Int(1),
    "object_size": Float(0, lo_open=True, doc="metres"),
    "footprint_scale": Float(0.5, 3, also=(list, tuple),
                             doc="top enlargement, or [lo, hi] drawn per scene"),
    "porous_fraction": Float(0, 1, hi_open=True, doc="share of porous objects (never seal)"),
    "reality_gap": Float(0, also=(dict,), doc="RealityGap scale: 0 none, 1 default"),
    "max_steps": Int(1, null=True),
    "max_consecutive_failures": Int(1, null=True),
    "action_mask": Bool(),
    "reward_map": Bool(),
    "object_set": _ObjectSet(),
    "camera": Choice("orthographic", "pinhole"),
    "motion": Choice("kinematic", "physics"),
}
_NET_RULES = {
    "variant": Choice("paper", "lite"),
    "heightmap_size": Int(1),
    "lite_width": Int(1),
    "lite_stride": Int(1),
    "refine_width": Int(0),
}
_FRACTION = dict(lo=0, hi=1, lo_open=True)


def _csar_schema() -> dict[str, Any]:
    from csar_torchrl.experiments.experiment import RESET_MODES
    from csar_torchrl.experiments.run_logger import LOGGER_BACKENDS
    from csar_torchrl.training.strategies import STRATEGIES, TOPOLOGIES

    return {
        "seed": Int(0),
        "num_threads": Int(1, doc="torch threads"),
        "strategy": Choice(*STRATEGIES),
        "num_sim": Int(0, doc="simulated agents"),
        "total_steps": Int(0, doc="CSAR iterations"),
        "parallel_envs": Bool(),
        "env.sim": Kwargs(rules=_ENV_RULES),
        "env.real": Kwargs(rules=_ENV_RULES),
        "net": Kwargs(rules=_NET_RULES),
        "agent": agent_kwargs(),
        "real_agent": agent_kwargs(),
        "consensus.topology": Choice(*TOPOLOGIES),
        "consensus.weights": Choice("metropolis", "max_degree"),
        "consensus.center_self_weight": Float(0, 1, lo_open=True, hi_open=True, null=True,
                                              doc="the star centre's (real robot's) own weight"),
        "consensus.order": Choice("cta", "atc"),
        "consensus.include_buffers": Bool(),
        "consensus.every": Int(1, doc="mix every k iterations"),
        "pretrain.level": Float(**_FRACTION, null=True, doc="sim success to pre-train to"),
        "pretrain.levels": ListOf(Float(**_FRACTION)),
        "pretrain.max_steps": Int(1),
        "pretrain.window": Int(1, null=True, doc="picks the pre-training level is measured over"),
        "pretrain.seed": Int(0),
        "pretrain.agent": agent_kwargs(),
        "pretrain.env_sim": Kwargs(rules=_ENV_RULES),
        "pretrain.net": Kwargs(rules=_NET_RULES, target="csar_torchrl.modules.SuctionNet"),
        "pretrain.cache_dir": Str(),
        "metrics.window": Int(1, doc="attempts in the windowed success"),
        "metrics.threshold": Float(**_FRACTION, doc="steps-to-threshold level"),
        "checkpoint.every": Int(1, doc="checkpoint and deterministic env reset period, steps"),
        "checkpoint.keep": Int(1),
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
        "frozen_eval.every": Int(0, doc="evaluation period, steps (0: off)"),
        "frozen_eval.robots": ListOf(Str()),
        "frozen_eval.cells": ListOf(Choice("sim", "real")),
        "frozen_eval.object_sets": ListOf(Choice("cubes", "cylinders", "novel", "mixed",
                                                 "unseen")),
        "frozen_eval.num_scenes": Int(1),
        "frozen_eval.picks_per_scene": Int(1),
        "frozen_eval.seed_stream": Int(0),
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
        "real_rank": Int(0, null=True), "real_host": Str(null=True), "device": Str(),
        "launch.nproc": Int(1, null=True, doc="ranks started on 127.0.0.1 by this command"),
        "dist.backend": Choice("auto", "gloo", "nccl"),
        "dist.timeout_s": Float(0, lo_open=True), "dist.init_timeout_s": Float(0, lo_open=True),
        "dist.master_addr": Str(null=True), "dist.master_port": Int(1, 65535, null=True),
        "dist.interface": Str(null=True), "dist.degraded": Bool(),
        "dist.degraded_grace_s": Float(0), "dist.allow_exposed_store": Bool(),
        "consensus.steps": Int(1), "metrics.disagreement_every": Int(0),
        "checkpoint.keep": Int(2, doc="distributed ranks may be one checkpoint apart"),
        "log_every": Int(1),
    })
    return s


def _pretrain_sim_schema() -> dict[str, Any]:
    from csar_torchrl.modules import SuctionNet

    return {
        "seed": Int(0), "device": Str(), "num_threads": Int(1), "run_dir": Str(null=True),
        "resume": Bool(), "overwrite": Bool(),
        "resume_allow_changes": ListOf(Str()),
        "env": Kwargs(rules={**_ENV_RULES,
                             "object_set": Choice("cubes", "cylinders", "novel", "unseen"),
                             "reward": Choice("graded", "binary", "clearance")},
                      target="csar_torchrl.envs.SimUR5Env"),
        "net": Kwargs(rules=_NET_RULES, target=SuctionNet),
        "agent": agent_kwargs(),
        "train.max_steps": Int(1), "train.success_target": Float(**_FRACTION),
        "train.success_window": Int(1), "train.checkpoint_every": Int(1),
        "logger.backend": Choice("csv", "tensorboard"),
    }


def _study_common() -> dict[str, Any]:
    return {"seeds": ListOf(Int(0), min_len=1), "csar_preset": Str(),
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
                              "eval_env": Choice("real", "sim", "auto"), "num_picks": Int(1),
                              "num_threads": Int(1)},
    "consensus_cartpole": lambda: {
        "seed": Int(0), "env.env_name": Str(), "agents.num_agents": Int(1),
        "model.num_cells": ListOf(Int(1)),
        "collector.frames_per_batch": Int(1), "collector.total_frames": Int(1),
        "collector.init_random_frames": Int(0), "collector.eps_start": Float(0, 1),
        "collector.eps_end": Float(0, 1), "collector.annealing_frames": Int(1),
        "buffer.buffer_size": Int(1), "buffer.batch_size": Int(1),
        "optim.lr": Float(0, lo_open=True), "loss.gamma": Float(0, 1),
        "loss.hard_update_freq": Int(1), "loss.num_updates": Int(1),
        "consensus.enabled": Bool(), "consensus.topology": Choice("complete", "ring", "star",
                                                                 "line"),
        "consensus.order": Choice("cta", "atc"), "consensus.every": Int(1),
        "consensus.steps": Int(1), "logger.log_interval": Int(1), "eval.num_episodes": Int(1),
    },
})
CHECKS: dict[str, tuple[Callable[[Mapping[str, Any]], str | None], ...]] = {
    "csar": (_csar_checks,),
}


def validate_recipe_config(recipe: str, cfg: Mapping[str, Any] | DictConfig) -> None:
    """Validates ``cfg`` against the schema of ``recipe`` (``"csar"``, ``"pretrain_sim"``, ...).

    Raises:
        ConfigError: listing each unknown key / bad value with the valid range.
    """
    if recipe not in SCHEMAS.names():
        raise ValueError(f"no config schema for recipe {recipe!r}; known: {SCHEMAS.names()}.")
    validate_config(cfg, SCHEMAS[recipe], checks=CHECKS.get(recipe, ()))

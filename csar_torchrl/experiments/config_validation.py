"""Recipe configs checked before any work starts: known keys, types, ranges, finiteness.

Every recipe calls :func:`validate_recipe_config` with its name first, so a bad
value fails in a second with a message naming the key, the value and the valid range, instead of
after the sim pre-training (unchecked, ``checkpoint.every=0`` is a ZeroDivisionError at the
first checkpoint, ``reality_gap=nan`` trains on blank observations). Unknown keys (typos) are errors
too, with the closest known key suggested; in a section of keyword arguments (``env.sim``,
``net``, ``agent``) the known keys are the parameters of the class it builds.

The rules are not written here: each config section is a schema dataclass next to what it
configures (:class:`~csar_torchrl.training.AgentConfig`, the envs' and the net's schemas, the
application's sections in :mod:`csar_torchrl.experiments.run_config`), its fields' types and
``metadata`` (:mod:`csar_torchrl.schema`) the rules, read with
:func:`~csar_torchrl.experiments.config_rules.rules_of`. Every size, count and seed has an upper
bound there, each with why its number: unchecked, ``seed=2**70`` overflows in
``seed_everything`` after the pre-training has written its cache, and ``agent.batch_size=10**9``
grows until the machine runs out of memory. Floats must be finite, booleans real booleans (hydra
reads ``maybe`` as a string), a number given to a string choice is told it must be a string.
Checks across keys (here): the heightmap is the net's size and big enough for its trunks
(:func:`~csar_torchrl.modules.min_heightmap_size`), and every agent's in-memory replay fits in
``MAX_REPLAY_BYTES``.

:data:`SCHEMAS` holds one schema per recipe, :data:`EXAMPLE_SCHEMAS` one per sota-style example
(``recipes/examples/``), and :func:`validate_recipe_config` checks against them. Every key of a
recipe's or example's own ``config.yaml`` must be in its schema (tests compose every recipe,
example and preset): add a field to the section's schema with any new option.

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

import torch
from omegaconf import DictConfig

from csar_torchrl.envs.objects import OBJECT_SETS, SHAPE_KINDS, parse_object_set
from csar_torchrl.envs.real import RealUR5Env
from csar_torchrl.experiments.config_rules import (
    ConfigError,
    Int,
    Rule,
    _is_number,
    _kind,
    rules_of,
    validate_config,
)
from csar_torchrl.experiments.run_config import (
    CartpoleConfig,
    CheckpointConfig,
    ConsensusConfig,
    CSARConfig,
    DistributedConfig,
    ExampleConfig,
    NovelObjectsConfig,
    PretrainSimConfig,
)
from csar_torchrl.modules import min_heightmap_size
from csar_torchrl.training.agent_config import AgentConfig

__all__ = ["EXAMPLE_SCHEMAS", "SCHEMAS", "ConfigError", "validate_recipe_config"]

#: bytes of every agent's replay storage (``storage: tensor``, RAM), estimated as
#: ``agents x replay_capacity x REPLAY_BYTES_PER_PIXEL x heightmap_size**2``; a quarter of a
#: 128 GiB machine
MAX_REPLAY_BYTES = 32 * 2**30
#: bytes a stored transition takes per heightmap pixel: colour (3 x uint8), depth (float32),
#: the action mask and a reward map (float32): ~10 B measured at 32x32 and 64x64, 14 B with
#: ``reward_map``
REPLAY_BYTES_PER_PIXEL = 14
#: keys renamed in a recipe config: old dotted key -> what to write now
RENAMED = {"checkpoint.reset_envs": "renamed checkpoint.env_resync (rebuild | reseed | never; "
                                    "'none' is now 'never')"}


class _ObjectSet(Rule):
    """An object set or a ``+`` composition of sets and shape kinds (envs.objects)."""

    def describe(self) -> str:
        return (f"one of {', '.join(OBJECT_SETS)}, or sets and shape kinds "
                f"({', '.join(SHAPE_KINDS)}) joined by '+'")

    def accepts(self, value: Any) -> bool:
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


class _Device(Rule):
    """A torch device string (``cpu``, ``cuda``, ``cuda:1``, ``mps``); ``null`` when allowed."""

    def describe(self) -> str:
        return "a torch device (cpu, cuda, cuda:0, mps, ...)"

    def accepts(self, value: Any) -> bool:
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


class _HydraNode(Rule):
    """A hydra node to instantiate: a mapping with a dotted ``_target_``."""

    def describe(self) -> str:
        return "a mapping with a _target_ (dotted path of a class or function)"

    def accepts(self, value: Any) -> bool:
        return isinstance(value, Mapping) and isinstance(value.get("_target_"), str)


#: the rules of the fields whose metadata names a ``kind`` (:mod:`csar_torchrl.schema`)
KINDS: dict[str, Callable[..., Rule]] = {"object_set": _ObjectSet, "device": _Device,
                                         "hydra_node": _HydraNode}
_CAPACITY = AgentConfig().replay_capacity


def _rules(schema: type) -> dict[str, Any]:
    """The rules of a schema dataclass's fields (dotted keys)."""
    return rules_of(schema, kinds=KINDS)


# ---------------------------------------------------------------------------- schemas
def _csar_schema() -> dict[str, Any]:
    s = _rules(CSARConfig)
    s.pop("consensus.steps")  # the distributed mixer's rounds per mix
    real = s["env.real"]  # the known keys are RealUR5Env's parameters
    real.closed = (RealUR5Env,)
    return s


def _distributed_schema() -> dict[str, Any]:
    s = _csar_schema()
    for key in ("strategy", "num_sim", "parallel_envs", "progress", "overwrite",
                "checkpoint.clean_on_finish", "resume_allow_changes"):
        s.pop(key)
    s.update({
        **_rules(DistributedConfig), "consensus.steps": _rules(ConsensusConfig)["steps"],
        "checkpoint.keep": Int(2, _rules(CheckpointConfig)["keep"].hi,
                               doc="distributed ranks may be one checkpoint apart"),
    })
    return s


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
    cap = agents.get("replay_capacity", _CAPACITY)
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
        return _replay_message("agent.replay_capacity", agent.get("replay_capacity", _CAPACITY),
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


class _Schemas(dict):
    """Recipe name -> schema (dotted key -> rule), each built on first use."""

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
    "pretrain_sim": lambda: _rules(PretrainSimConfig),
    "novel_objects": lambda: _rules(NovelObjectsConfig),
    "consensus_cartpole": lambda: _rules(CartpoleConfig),
})


# ---------------------------------------------------------------------------- examples
# The TorchRL sota-style examples (recipes/examples/<name>/<name>.py, config.yaml there). Their
# ``env`` / ``net`` sections are SimUR5Env / SuctionNet keyword arguments like the recipes', less
# the keys the example sets itself (:data:`_EXAMPLE_OWN_KEYS`).


#: section -> key -> what sets it in the examples (a value there would be passed twice)
_EXAMPLE_OWN_KEYS = {
    "env": {"seed": "the top-level seed (env k: seed + k)", "device": "the top-level device"},
    "net": {"heightmap_size": "env.heightmap_size"},
}


_DQN_ONLY = ("collector.init_random_frames", "buffer.prioritized", "optim.optimizer",
             "logger.test_interval", "logger.num_test_episodes", "logger.success_window")


def _example_schema(drop: tuple[str, ...]) -> dict[str, Any]:
    """:class:`~csar_torchrl.experiments.run_config.ExampleConfig`'s rules less ``drop`` (keys
    or sections)."""
    return {k: r for k, r in _rules(ExampleConfig).items()
            if not any(k == d or k.startswith(d + ".") for d in drop)}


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
EXAMPLE_SCHEMAS = _Schemas({
    "dqn_suction": lambda: _example_schema(("agents", "consensus")),
    "csar_trainer": lambda: _example_schema(_DQN_ONLY + tuple(
        f"consensus.{k}" for k in ("weights", "center_self_weight", "include_buffers", "steps"))),
})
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
    validate_config(cfg, schema, checks=CHECKS.get(recipe, ()), renamed=RENAMED)

"""One schema dataclass per config section: its fields are what the section's class takes, its
metadata are the validator's rules, and a value out of range fails naming the field."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from csar_torchrl.envs import SimUR5Env
from csar_torchrl.envs.env_config import RealEnvConfig, SimEnvConfig
from csar_torchrl.envs.real import RealUR5Env
from csar_torchrl.envs.real.cell.backend_options import (
    MotionOptions,
    PickOptions,
    RecoveryOptions,
    ResetOptions,
)
from csar_torchrl.experiments.config_rules import Int, Kwargs, rules_of
from csar_torchrl.experiments.run_config import (
    CartpoleConfig,
    CSARConfig,
    DistributedConfig,
    ExampleConfig,
    NovelObjectsConfig,
    PretrainSimConfig,
)
from csar_torchrl.modules import SuctionNet
from csar_torchrl.modules.net_config import NetConfig
from csar_torchrl.schema import REQUIRED, check_fields
from csar_torchrl.training import AgentConfig


@pytest.mark.parametrize("schema, target", [
    (SimEnvConfig, SimUR5Env), (RealEnvConfig, RealUR5Env), (NetConfig, SuctionNet)])
def test_a_kwargs_schema_names_only_parameters_of_its_class(schema, target):
    """The schema holds the rules, the class's signature the keys and defaults."""
    params = inspect.signature(target.__init__).parameters
    fields = {f.name for f in dataclasses.fields(schema)}
    assert fields <= set(params) - {"self"}
    assert all(f.default == REQUIRED for f in dataclasses.fields(schema))


@pytest.mark.parametrize("options", [PickOptions, MotionOptions, ResetOptions, RecoveryOptions])
def test_real_option_groups_carry_their_ranges(options):
    """Each option group's own checks and its metadata agree at the defaults."""
    check_fields(options())
    assert all("doc" in f.metadata for f in dataclasses.fields(options)
               if f.name != "operator_prompt")


def test_the_agent_takes_its_config_and_saves_all_of_it():
    import torch
    from torchrl.data import Categorical

    from csar_torchrl.training import PixelDQNAgent

    config = AgentConfig(batch_size=2, weight_decay=1e-4, alpha=0.7, beta=0.5,
                         storage="tensor", device=torch.device("cpu"), precision="fp32")
    agent = PixelDQNAgent(torch.nn.Conv2d(1, 1, 1), action_spec=Categorical(16), config=config)
    saved = agent.state_dict()["config"]
    assert saved == {**dataclasses.asdict(config), "num_actions": 16}
    assert {"weight_decay", "alpha", "beta", "storage", "device"} <= set(saved)
    assert agent.config.device == "cpu" and agent.optimizer.defaults["weight_decay"] == 1e-4


@pytest.mark.parametrize("bad, message", [
    ({"batch_size": 513}, "AgentConfig.batch_size=513: must be >= 0 and <= 512"),
    ({"lr": 0.0}, "AgentConfig.lr=0.0: must be > 0 (learning rate)"),
    ({"gamma": float("nan")}, "AgentConfig.gamma=nan: must be >= 0 and <= 1"),
    ({"target_update": "polyak"}, "AgentConfig.target_update='polyak': must be one of hard, soft"),
])
def test_an_agent_config_out_of_range_fails_naming_the_field(bad, message):
    with pytest.raises(ValueError) as err:
        AgentConfig(**bad)
    assert message in str(err.value)


@pytest.mark.parametrize("schema", [AgentConfig, CSARConfig, DistributedConfig, ExampleConfig,
                                    PretrainSimConfig, NovelObjectsConfig, CartpoleConfig])
def test_every_size_count_and_period_has_an_upper_bound(schema):
    """An integer field is a size, count, period or seed: it needs its upper bound."""
    def ints(key, rule):
        if isinstance(rule, Kwargs):
            for sub, r in rule.rules.items():
                yield from ints(f"{key}.{sub}", r)
        elif isinstance(getattr(rule, "item", None), Int):
            yield key, rule.item
        elif isinstance(rule, Int):
            yield key, rule

    kinds = {k: (lambda **kw: Int(0, 1)) for k in ("object_set", "device", "hydra_node")}
    rules = rules_of(schema, kinds=kinds)
    assert [k for key, rule in rules.items() for k, r in ints(key, rule) if r.hi is None] == []

"""The pre-training cache key: one key per pre-training, versioned, over the resolved sections."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from csar_torchrl.experiments import pretrain
from csar_torchrl.experiments.pretrain import PRETRAIN_KEY_VERSION, pretrain_key, pretrain_spec

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config" / "csar"


def _cfg():
    with initialize_config_dir(str(CONFIG_DIR), version_base=None):
        cfg = compose("config")
    OmegaConf.set_struct(cfg, False)  # the tests merge in keys the recipe leaves out
    return cfg


def test_the_same_config_gives_the_same_key():
    assert pretrain_key(_cfg()) == pretrain_key(_cfg())
    copy = OmegaConf.create(OmegaConf.to_container(_cfg(), resolve=True))
    assert pretrain_key(copy) == pretrain_key(_cfg())


@pytest.mark.parametrize("change", [
    {"env": {"sim": {"num_objects": 7}}},
    {"env": {"sim": {"reward": "binary"}}},
    {"net": {"lite_width": 8}},
    {"agent": {"lr": 0.123}},
    {"agent": {"average_decay": 0.99}},
    {"pretrain": {"seed": 1}},
    {"pretrain": {"agent": {"replay_capacity": 99}}},
    {"pretrain": {"env_sim": {"object_set": "cubes"}}},
    {"pretrain": {"level_measure": "frozen"}},
    {"pretrain": {"frozen": {"num_scenes": 3}}},
    {"pretrain": {"window": 50}},
    {"metrics": {"window": 30}},
    {"checkpoint": {"every": 7}},
    {"checkpoint": {"env_resync": "reseed"}},
])
def test_any_changed_field_gives_another_key(change):
    assert pretrain_key(OmegaConf.merge(_cfg(), change)) != pretrain_key(_cfg())


@pytest.mark.parametrize("change", [
    {"pretrain": {"level": 0.9}}, {"pretrain": {"levels": [0.5]}},
    {"pretrain": {"max_steps": 5}}, {"pretrain": {"cache_dir": "elsewhere"}},
    {"metrics": {"threshold": 0.5}}, {"env": {"real": {"num_objects": 3}}},
    {"consensus": {"topology": "ring"}}, {"total_steps": 3}, {"seed": 9},
])
def test_what_does_not_change_the_pretraining_keeps_the_key(change):
    assert pretrain_key(OmegaConf.merge(_cfg(), change)) == pretrain_key(_cfg())


def test_a_setting_at_its_default_is_the_cache_of_the_setting_left_out():
    stated = OmegaConf.merge(_cfg(), {"env": {"sim": {"porous_fraction": 0.0}},
                                      "net": {"refine_width": 0}})
    assert "porous_fraction" not in _cfg().env.sim and "refine_width" not in _cfg().net
    assert pretrain_key(stated) == pretrain_key(_cfg())


def test_the_key_carries_its_version(monkeypatch):
    spec = pretrain_spec(_cfg())
    assert spec["version"] == PRETRAIN_KEY_VERSION >= 2
    assert set(spec) == {"version", "env_sim", "net", "agent", "pretrain", "window", "checkpoint"}
    key = pretrain_key(_cfg())
    monkeypatch.setattr(pretrain, "PRETRAIN_KEY_VERSION", PRETRAIN_KEY_VERSION + 1)
    assert pretrain_key(_cfg()) != key

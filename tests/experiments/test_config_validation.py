"""Recipe configs are validated before any work: each bad value names key, value and range."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from csar_torchrl.experiments import run_experiment
from csar_torchrl.experiments.config_validation import (
    SCHEMAS,
    ConfigError,
    validate_recipe_config,
)

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "recipes" / "config"


def _compose(recipe, *overrides):
    with initialize_config_dir(str(CONFIGS / recipe), version_base=None):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize("recipe", SCHEMAS.names())
@pytest.mark.parametrize("preset", ["default", "smoke"])
def test_every_recipe_config_and_preset_is_valid(recipe, preset):
    validate_recipe_config(recipe, _compose(recipe, f"preset={preset}"))


def test_porous_cell_option_is_valid_and_reaches_both_cells():
    cfg = _compose("csar", "preset=smoke", "+cell=porous")
    validate_recipe_config("csar", cfg)
    assert cfg.env.sim.porous_fraction == 0.3 and cfg.env.real.porous_fraction == 0.2


@pytest.mark.parametrize("override, message", [
    ("checkpoint.every=0", "checkpoint.every=0: must be an integer >= 1"),
    ("total_steps=-5", "total_steps=-5: must be an integer >= 0"),
    ("metrics.threshold=1.5", "metrics.threshold=1.5: must be a finite number > 0 and <= 1"),
    ("num_sim=2.5", "num_sim=2.5: must be an integer >= 0"),
    ("parallel_envs=maybe", "parallel_envs='maybe': must be true or false"),
    ("env.real.reality_gap=nan", "env.real.reality_gap=nan: must be a finite number >= 0"),
    ("agent.lr=-1e-3", "agent.lr=-0.001: must be a finite number > 0"),
    ("consensus.topology=tree", "consensus.topology='tree': must be one of star, complete"),
    ("pretrain.levels=[0.3,2]", "pretrain.levels=[0.3, 2]: item 1 (2) must be a finite number"),
    ("+chekpoint.every=5", "chekpoint: unknown key; did you mean checkpoint?"),
    ("+checkpoint.evry=5", "checkpoint.evry: unknown key; did you mean every?"),
    ("+agent.learning_rate=1e-3", "agent.learning_rate: unknown key (PixelDQNAgent takes"),
    ("+env.sim.num_object=3", "env.sim.num_object: unknown key (SimUR5Env takes"),
    ("strategy=shared_replay num_sim=0", "strategy shared_replay needs num_sim >= 1"),
    ("env.sim.object_set=mixd", "env.sim.object_set='mixd': must be one of cubes, cylinders"),
    ("agent.augment=perhaps", "agent.augment='perhaps': must be true or false"),
    ("agent.dense_reward_weight=-1", "agent.dense_reward_weight=-1: must be a finite number >= 0"),
    ("+env.sim.reward_map=sometimes", "env.sim.reward_map='sometimes': must be true or false"),
    ("+env.real.porous_fraction=1.0",
     "env.real.porous_fraction=1.0: must be a finite number >= 0 and < 1"),
    ("consensus.center_self_weight=1.0",
     "consensus.center_self_weight=1.0: must be a finite number > 0 and < 1"),
    ("consensus.center_self_weight=0.5 consensus.topology=ring",
     "topology 'ring' has no centre; set consensus.topology=star"),
])
def test_bad_csar_values_are_named_with_their_range(tmp_path, override, message):
    cfg = _compose("csar", "preset=smoke", *override.split())
    with pytest.raises(ConfigError) as err:
        validate_recipe_config("csar", cfg)
    assert message in str(err.value)


def test_several_errors_are_reported_together():
    cfg = _compose("csar", "checkpoint.every=0", "total_steps=-5", "metrics.threshold=1.5")
    with pytest.raises(ConfigError) as err:
        validate_recipe_config("csar", cfg)
    text = str(err.value)
    assert all(k in text for k in ("checkpoint.every=0", "total_steps=-5", "threshold=1.5"))


def test_bad_config_fails_before_any_pretraining_or_run_folder(tmp_path, monkeypatch):
    import csar_torchrl.experiments.experiment as experiment

    def no_work(*args, **kwargs):
        raise AssertionError("work started before the config was validated")

    monkeypatch.setattr(experiment, "ensure_pretrained", no_work)
    monkeypatch.setattr(experiment, "train", no_work)
    cfg = _compose("csar", "preset=smoke", "checkpoint.every=0", f"runs_root={tmp_path}/runs",
                   f"pretrain.cache_dir={tmp_path}/pre")
    with pytest.raises(ConfigError, match="checkpoint.every=0"):
        run_experiment(cfg)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "pre").exists()


def test_list_items_are_checked_one_by_one():
    cfg = _compose("novel_objects", "seeds=[1,2.5]")
    with pytest.raises(ConfigError, match=r"seeds=\[1, 2.5\]: item 1"):
        validate_recipe_config("novel_objects", cfg)


@pytest.mark.parametrize("recipe, override, message", [
    ("pretrain_sim", "train.success_target=1.5", "train.success_target=1.5"),
    ("pretrain_sim", "+net.width=3", "net.width: unknown key (SuctionNet takes"),
    ("csar_distributed", "checkpoint.keep=1", "checkpoint.keep=1: must be an integer >= 2"),
    ("csar_distributed", "dist.master_port=70000", "dist.master_port=70000"),
    ("consensus_cartpole", "loss.gamma=nan", "loss.gamma=nan"),
    ("novel_objects", "eval_env=both", "eval_env='both': must be one of real, sim, auto"),
])
def test_other_recipes_are_validated_too(recipe, override, message):
    with pytest.raises(ConfigError) as err:
        validate_recipe_config(recipe, _compose(recipe, "preset=smoke", override))
    assert message in str(err.value)


def test_recipe_script_refuses_bad_config_before_any_work(tmp_path):
    """Through hydra, as a user runs it: exit code 1, the message, no run folder, no pretrain."""
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "csar.py"), "preset=smoke", "checkpoint.every=0",
         f"runs_root={tmp_path / 'runs'}", f"pretrain.cache_dir={tmp_path / 'pre'}"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 1
    assert "checkpoint.every=0: must be an integer >= 1" in proc.stderr
    assert not (tmp_path / "pre").exists()
    assert not any((tmp_path / "runs").rglob("*.csv"))


def test_paper_preset_is_the_papers_scale():
    from hydra.utils import instantiate

    cfg = _compose("csar", "preset=paper")
    validate_recipe_config("csar", cfg)
    assert cfg.net.variant == "paper" and cfg.net.heightmap_size == 224
    assert abs(cfg.env.sim.heightmap_resolution - 0.002) < 1e-12  # 0.448 m / 224
    assert (cfg.env.sim.camera, cfg.env.sim.motion) == ("pinhole", "physics")
    assert list(cfg.env.real.camera_resolution) == [1280, 720]
    assert cfg.agent.lr == 1e-4 and cfg.agent.annealing_num_steps == cfg.total_steps == 270
    net = instantiate(cfg.net)
    assert sum(p.numel() for p in net.parameters()) > 20e6  # 2x ResNet-18

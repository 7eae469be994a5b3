"""Recipe configs are validated before any work: each bad value names key, value and range."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from csar_torchrl.experiments import run_experiment
from csar_torchrl.experiments.config_validation import (
    SCHEMAS,
    ConfigError,
    validate_recipe_config,
)
from tests._launch import child_env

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
    option = OmegaConf.load(REPO / "recipes" / "config" / "csar" / "cell" / "porous.yaml").env
    assert cfg.env.sim.porous_fraction == option.sim.porous_fraction > 0.0
    assert cfg.env.real.porous_fraction == option.real.porous_fraction > 0.0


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
    ("+agent.learning_rate=1e-3", "agent.learning_rate: unknown key (AgentConfig takes"),
    ("+agent.batch_sise=4", "agent.batch_sise: unknown key (AgentConfig takes act_in_eval_mode"),
    ("+agent.batch_sise=4", "weight_decay); did you mean batch_size?"),
    ("+agent.device=gpu0", "agent.device='gpu0': must be a torch device (cpu, cuda"),
    ("checkpoint.env_resync=none", "checkpoint.env_resync='none': must be one of rebuild, "
                                   "reseed, never"),
    ("~checkpoint.env_resync +checkpoint.reset_envs=rebuild",
     "checkpoint.reset_envs: unknown key; renamed checkpoint.env_resync (rebuild | reseed | "
     "never; 'none' is now 'never')"),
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
        capture_output=True, text=True, timeout=120, cwd=tmp_path, env=child_env())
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
    assert cfg.agent.annealing_num_steps == cfg.total_steps  # exploration anneals over the run
    net = instantiate(cfg.net)
    assert sum(p.numel() for p in net.parameters()) > 20e6  # 2x ResNet-18


# ------------------------------------------------------------------ D7: bounds before any work
# Each of the issue's reproductions passed validation (or got a misleading message) and failed
# only after the sim pre-training: an overflow, a MemoryError, a 20 GB process, a dry run on a
# string. Each now fails in the validator, naming the key, the problem and the valid range.
REPRODUCTIONS = [
    ("seed=1180591620717411303424",
     "seed=1180591620717411303424: must be an integer >= 0 and <= 4294967295"),
    ("agent.batch_size=1000000000",
     "agent.batch_size=1000000000: must be an integer >= 0 and <= 512"),
    ("agent.replay_capacity=1e12",
     "agent.replay_capacity=1000000000000.0: must be an integer >= 1 and <= 1000000, not a float"),
    ("agent.replay_capacity=1000000000000",
     "agent.replay_capacity=1000000000000: must be an integer >= 1 and <= 1000000"),
    ("net.heightmap_size=7", "net.heightmap_size=7: must be an integer >= 8 and <= 512"),
    ("+env.real.dry_run=maybe",
     "env.real.dry_run='maybe': must be true or false, not a string"),
    ("+env.real.motion.travel_speed=nan",
     "env.real.motion.travel_speed=nan: must be a finite number > 0, not a non-finite number"),
]


@pytest.mark.parametrize("override, message", REPRODUCTIONS)
def test_issue_reproductions_are_refused_by_the_validator(override, message):
    cfg = _compose("csar", "preset=smoke", override)
    with pytest.raises(ConfigError) as err:
        validate_recipe_config("csar", cfg)
    assert message in str(err.value)
    assert "kinematic" not in str(err.value)  # never the sim's motion choice for a real option


@pytest.mark.parametrize("override, message", [
    # every size / count / seed that scales memory or time has an upper bound
    ("pretrain.seed=4294967296", "pretrain.seed=4294967296: must be an integer >= 0 and <= "),
    ("seed=-1", "seed=-1: must be an integer >= 0 and <= 4294967295"),
    ("num_sim=100000", "num_sim=100000: must be an integer >= 0 and <= 64"),
    ("total_steps=10000000000", "total_steps=10000000000: must be an integer >= 0 and <= 1000000"),
    ("pretrain.max_steps=10000000", "pretrain.max_steps=10000000: must be an integer >= 1 and <="),
    ("num_threads=100000", "num_threads=100000: must be an integer >= 1 and <= 256"),
    ("net.heightmap_size=100000", "net.heightmap_size=100000: must be an integer >= 8 and <= 512"),
    ("+net.lite_width=100000", "net.lite_width=100000: must be an integer >= 1 and <= 256"),
    ("net.lite_stride=3", "net.lite_stride=3: must be one of 1, 2, 4, 8"),
    ("env.sim.num_objects=100000", "env.sim.num_objects=100000: must be an integer >= 1 and <="),
    ("frozen_eval.num_scenes=100000000", "frozen_eval.num_scenes=100000000: must be an integer"),
    ("frozen_eval.picks_per_scene=100000", "frozen_eval.picks_per_scene=100000: must be an "),
    ("+frozen_eval.seed_stream=2147", "frozen_eval.seed_stream=2147: must be an integer >= 0 and "
                                      "<= 2146"),
    ("checkpoint.keep=100000", "checkpoint.keep=100000: must be an integer >= 1 and <= 100"),
    ("agent.annealing_num_steps=10000000000", "agent.annealing_num_steps=10000000000: must be"),
    ("+env.real.camera_resolution=[100000,100000]",
     "env.real.camera_resolution=[100000, 100000]: item 0 (100000) must be an integer >= 1 and "
     "<= 4096"),
    ("+env.real.camera_resolution=[320]", "env.real.camera_resolution=[320]: must be a list of 2"),
    # floats are finite, booleans booleans, a number given to a string choice is told so
    ("env.sim.object_size=inf", "env.sim.object_size=inf: must be a finite number > 0, not a "
                                "non-finite number"),
    ("env.sim.motion=nan", "env.sim.motion=nan: must be a string (kinematic | physics), not a "
                           "non-finite number"),
    ("env.sim.camera=1", "env.sim.camera=1: must be a string (orthographic | pinhole), not an "
                         "integer"),
    ("env.sim.object_set=3", "env.sim.object_set=3: must be a string (one of cubes"),
    ("+env.sim.motion.travel_speed=nan", "env.sim.motion={'travel_speed': nan}: must be a "
                                         "string (kinematic | physics), not a section"),
    ("+env.real.motion=kinematic", "env.real.motion='kinematic': must be a section of keyword "
                                   "arguments (MotionOptions: descent_speed"),
    ("+env.real.reset.mode=magic", "env.real.reset.mode='magic': must be one of robot, operator"),
    ("+env.real.pick.grip_timeout=-1",
     "env.real.pick.grip_timeout=-1: must be a finite number > 0"),
    ("+env.real.motion.speed=1", "env.real.motion.speed: unknown key (MotionOptions takes"),
    ("agent.prioritized=1", "agent.prioritized=1: must be true or false, not an integer"),
    # unknown keys are caught here, before any env is built
    ("+env.real.travel_speed=0.3", "env.real.travel_speed: unknown key (RealUR5Env takes"),
    ("+env.real.num_object=3", "env.real.num_object: unknown key (RealUR5Env takes"),
    # across keys: the net's smallest heightmap, the envs' size, the replays' memory
    ("net.lite_stride=8 net.heightmap_size=8",
     "net.heightmap_size=8: the lite net (stride 8) needs a heightmap of at least 9 pixels"),
    ("net.variant=paper net.heightmap_size=16",
     "net.heightmap_size=16: the paper net (stride 32) needs a heightmap of at least 17 pixels"),
    ("+pretrain.net.lite_stride=8 net.heightmap_size=8", "smaller pretrain.net.lite_stride"),
    ("env.sim.heightmap_size=48", "env.sim.heightmap_size=48: the net is built for "
                                  "net.heightmap_size=32"),
    ("net.heightmap_size=224 agent.replay_capacity=100000",
     "agent.replay_capacity=100000: 3 replay(s) of 100000 transitions at 224x224 need ~196"),
    ("net.heightmap_size=224 pretrain.agent.replay_capacity=100000",
     "pretrain.agent.replay_capacity=100000: 1 replay(s)"),
])
def test_whole_rule_table_has_bounds_and_clear_messages(override, message):
    cfg = _compose("csar", "preset=smoke", *override.split())
    with pytest.raises(ConfigError) as err:
        validate_recipe_config("csar", cfg)
    assert message in str(err.value)


@pytest.mark.parametrize("override", [
    "net.lite_stride=8 net.heightmap_size=9", "net.variant=paper net.heightmap_size=17",
    "+env.real.motion.travel_speed=0.25", "+env.real.motion=null", "+env.real.dry_run=true",
    "seed=4294967295", "net.heightmap_size=224 agent.replay_capacity=100000 "
                       "+agent.storage=memmap pretrain.agent.replay_capacity=1500",
])
def test_values_at_the_bounds_pass(override):
    validate_recipe_config("csar", _compose("csar", "preset=smoke", *override.split()))


@pytest.mark.parametrize("recipe, override, message", [
    ("pretrain_sim", "seed=1180591620717411303424", "seed=1180591620717411303424: must be"),
    ("pretrain_sim", "env.heightmap_size=8 net.lite_stride=8",
     "env.heightmap_size=8: the lite net (stride 8) needs a heightmap of at least 9"),
    ("pretrain_sim", "env.heightmap_size=224 agent.replay_capacity=1000000",
     "agent.replay_capacity=1000000: 1 replay(s) of 1000000 transitions at 224x224"),
    ("pretrain_sim", "agent.batch_size=1000000000", "agent.batch_size=1000000000: must be an "
                                                    "integer >= 0 and <= 512"),
    ("csar_distributed", "seed=99999999999", "seed=99999999999: must be an integer >= 0 and"),
    ("csar_distributed", "+env.real.dry_run=maybe", "env.real.dry_run='maybe': must be true or"),
    ("csar_distributed", "consensus.steps=100000000", "consensus.steps=100000000: must be an"),
    ("consensus_cartpole", "buffer.buffer_size=1000000000000", "buffer.buffer_size="),
    ("consensus_cartpole", "agents.num_agents=100000", "agents.num_agents=100000: must be an"),
    ("novel_objects", "seeds=[0,5000000000]", "seeds=[0, 5000000000]: item 1 (5000000000) must"),
    ("novel_objects", "num_picks=1000000000", "num_picks=1000000000: must be an integer >= 1 and"),
])
def test_other_recipes_have_the_bounds_too(recipe, override, message):
    with pytest.raises(ConfigError) as err:
        validate_recipe_config(recipe, _compose(recipe, "preset=smoke", *override.split()))
    assert message in str(err.value)


def _int_rules(key, spec):
    from csar_torchrl.experiments.config_rules import Int, Kwargs, ListOf

    if isinstance(spec, Kwargs):
        for sub, rule in spec.rules.items():
            yield from _int_rules(f"{key}.{sub}", rule)
    elif isinstance(spec, ListOf):
        yield from _int_rules(f"{key}[]", spec.item)
    elif isinstance(spec, Int):
        yield key, spec


@pytest.mark.parametrize("recipe", SCHEMAS.names())
def test_every_integer_rule_has_an_upper_bound(recipe):
    """A new integer option needs its upper bound (a size, count, period or seed)."""
    unbounded = [k for key, spec in SCHEMAS[recipe].items()
                 for k, rule in _int_rules(key, spec) if rule.hi is None]
    assert unbounded == []


def test_min_heightmap_size_is_what_the_nets_train_on():
    """The trunks' coarse map needs 2x2 cells: one side smaller and a batch of one fails."""
    import torch

    from csar_torchrl.modules import SuctionNet, min_heightmap_size

    for variant, kw in (("lite", {"lite_stride": 8}), ("paper", {})):
        side = min_heightmap_size(variant, **kw)
        for h, fits in ((side - 1, False), (side, True)):
            net = SuctionNet(variant, heightmap_size=h, **kw).train()
            color = torch.zeros(1, 3, h, h, dtype=torch.uint8)
            try:
                net(color, torch.zeros(1, 1, h, h)).sum().backward()
                ran = True
            except ValueError:
                ran = False
            assert ran == fits, (variant, h)


@pytest.mark.parametrize("override, message", REPRODUCTIONS[:1] + REPRODUCTIONS[5:6])
def test_invalid_config_writes_no_pretraining_cache(tmp_path, monkeypatch, override, message):
    """run_experiment refuses before the run folder, the pre-training cache or an env exist."""
    import csar_torchrl.experiments.build as build
    import csar_torchrl.experiments.experiment as experiment

    built = []
    real_make_env = build.make_env
    monkeypatch.setattr(build, "make_env",
                        lambda *a, **kw: built.append(a) or real_make_env(*a, **kw))
    cfg = _compose("csar", "preset=smoke", override, f"runs_root={tmp_path}/runs",
                   f"pretrain.cache_dir={tmp_path}/pre")
    with pytest.raises(ConfigError, match=re.escape(message)):
        experiment.run_experiment(cfg)
    assert built == [] and not (tmp_path / "pre").exists() and not (tmp_path / "runs").exists()


@pytest.mark.parametrize("override, message", REPRODUCTIONS[:1] + REPRODUCTIONS[5:6])
def test_recipe_script_refuses_issue_reproductions_within_seconds(tmp_path, override, message):
    """``python recipes/csar.py preset=smoke <override>``: exit 1 and the message, no cache."""
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / "csar.py"), "preset=smoke", override,
         f"runs_root={tmp_path / 'runs'}", f"pretrain.cache_dir={tmp_path / 'pre'}"],
        capture_output=True, text=True, timeout=120, cwd=tmp_path, env=child_env())
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert message in proc.stderr
    assert time.monotonic() - t0 < 60  # the imports; a pre-training would take longer
    assert not (tmp_path / "pre").exists()
    assert not any((tmp_path / "runs").rglob("*.csv"))

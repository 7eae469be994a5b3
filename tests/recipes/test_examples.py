"""The TorchRL sota-style examples (recipes/examples/*) end to end on their smoke configs, and
the pieces they are built from: config validation before any work, the device, episode stats,
timings and the progress bar."""

import csv
import importlib.util
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl._utils import get_available_device

from csar_torchrl.experiments.config_rules import ConfigError, Int
from csar_torchrl.experiments.config_validation import EXAMPLE_SCHEMAS, validate_recipe_config
from tests._launch import child_env

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "recipes" / "examples"
SCRIPTS = {name: EXAMPLES / name / f"{name}.py" for name in ("dqn_suction", "csar_trainer")}


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(path.parent))
    return module


def _launch(script, *overrides, timeout=400):
    """``script overrides`` in a child that imports this worktree's package."""
    return subprocess.run([sys.executable, str(script), *overrides], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env=child_env())


def _run(script, *overrides):
    proc = _launch(script, "preset=smoke", *overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _rows(path):
    with open(path) as f:
        return [(int(float(s)), float(v)) for s, v in csv.reader(f)]


def test_dqn_suction_smoke_writes_into_hydras_output_folder(tmp_path):
    out = tmp_path / "hydra_out"
    proc = _run(SCRIPTS["dqn_suction"], "device=null", f"hydra.run.dir={out}")
    assert "frames 12" in proc.stdout
    assert f"device {get_available_device()}" in proc.stdout  # null: torchrl's choice
    assert "12/12" in proc.stderr  # the tqdm progress bar ran to the end
    logs = out / "logs" / "dqn_suction"
    hparams = (logs / "texts" / "hparams0.txt").read_text()
    assert "loss.loss_function: smooth_l1" in hparams and "env.heightmap_size: 16" in hparams
    scalars = logs / "scalars"
    losses = _rows(scalars / "train" / "loss.csv")
    assert [s for s, _ in losses] == [2, 4, 6, 8, 10, 12]  # one update per 2-frame batch
    assert all(torch.isfinite(torch.tensor(v)) for _, v in losses)
    # test_interval 6 of 12 frames: evaluated at 6 and at the last batch, each step once
    assert [s for s, _ in _rows(scalars / "eval" / "success.csv")] == [6, 12]
    assert [s for s, _ in _rows(scalars / "eval" / "return.csv")] == [6, 12]
    # RewardSum / StepCounter: episodes of max_steps=5 end at frames 5 and 10 (2 per batch)
    lengths = _rows(scalars / "train" / "episode_length.csv")
    assert [s for s, _ in lengths] == [6, 10] and all(v == 5.0 for _, v in lengths)
    assert [s for s, _ in _rows(scalars / "train" / "episode_reward.csv")] == [6, 10]
    for phase in ("collect", "rb_extend", "train", "eval"):  # timeit, as sota logs it
        assert _rows(scalars / "time" / f"{phase}.csv"), phase
    state = torch.load(out / "final_net.pt", weights_only=True)
    assert any("running_mean" in k for k in state)
    assert not (ROOT / "outputs").exists() or not any((ROOT / "outputs").rglob("final_net.pt"))


def test_dqn_suction_config_smoke_alias_runs_on_cpu(tmp_path, capsys):
    """``--config-name config_smoke`` is ``preset=smoke``; ``device=cpu`` runs everything there."""
    assert _cfg("dqn_suction", config="config_smoke") == _smoke_cfg("dqn_suction")
    script = _load("dqn_suction", SCRIPTS["dqn_suction"])
    run_dir = tmp_path / "run"
    script.main.__wrapped__(_cfg("dqn_suction", "device=cpu", "progress=false",
                                 f"run_dir={run_dir}", config="config_smoke"))
    last = capsys.readouterr().out.splitlines()[-1]
    assert "frames 12" in last and "device cpu" in last
    state = torch.load(run_dir / "final_net.pt", weights_only=True)
    assert all(v.device.type == "cpu" for v in state.values())


@pytest.mark.parametrize("device", ["cpu", "null"])
def test_csar_trainer_smoke_mixes_every_step_into_run_dir(tmp_path, capsys, device):
    script = _load("csar_trainer", SCRIPTS["csar_trainer"])
    run_dir = tmp_path / "run"
    script.main.__wrapped__(_smoke_cfg("csar_trainer", f"run_dir={run_dir}", f"device={device}"))
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("mixes"))
    mixes, before, after = int(line.split()[1]), float(line.split()[3]), float(line.split()[5])
    assert mixes == 6  # 12 frames / 2 per batch, 1 optimizer step each, CTA every step
    assert after < 0.05 * before  # complete graph of 2: each mix averages the two nets
    expected = "cpu" if device == "cpu" else get_available_device()
    assert f"device {expected}" in line
    state = torch.load(run_dir / "final_nets.pt", weights_only=True)
    assert sorted(state) == ["agent0", "agent1"]
    scalars = run_dir / "logs" / "csar_trainer" / "scalars"
    for name in ("loss_agent0", "loss_agent1", "success", "epsilon"):
        assert _rows(scalars / f"{name}.csv"), name
    assert all(torch.isfinite(torch.tensor(v)) for _, v in _rows(scalars / "loss_agent0.csv"))
    # RewardSum / StepCounter: both agents' first episodes (max_steps=5) end at frame 10
    assert _rows(scalars / "episode_length.csv") == [(10, 5.0)]
    assert [s for s, _ in _rows(scalars / "episode_reward.csv")] == [10]
    timed = {p.stem for p in (scalars / "time" / "hook").glob("*.csv")}
    assert {"to_replay_layout", "extend", "sample", "OptimizerHook"} <= timed
    assert "agents.num_agents: 2" in (run_dir / "logs" / "csar_trainer" / "texts" /
                                      "hparams0.txt").read_text()


# ------------------------------------------------------------------ config validation
BAD_VALUES = [  # (override, what the message says); each refused before any env is built
    ("collector.total_frames=-5", "collector.total_frames=-5: must be an integer >= 1"),
    ("collector.total_frames=abc", "collector.total_frames='abc': must be an integer >= 1"),
    ("collector.total_frames=2.5", "collector.total_frames=2.5: must be an integer >= 1"),
    ("buffer.batch_size=0", "buffer.batch_size=0: must be an integer >= 1"),
    ("+colector.total_frames=4", "colector: unknown key; did you mean collector?"),
    ("+buffer.batchsize=4", "buffer.batchsize: unknown key; did you mean batch_size?"),
    ("+env.num_object=3", "env.num_object: unknown key (SimUR5Env takes"),
    ("device=cdua", "device='cdua': must be a torch device"),
    ("+net.heightmap_size=16", "net.heightmap_size: set by the example from env.heightmap_size"),
    ("collector.eps_end=0.9", "collector.eps_end=0.9: epsilon anneals from"),
    ("net.variant=paper", "env.heightmap_size=16: the paper net (stride 32) needs a heightmap"),
]
CASES = [(name, *case) for name in SCRIPTS for case in BAD_VALUES] + [
    ("csar_trainer", "consensus.topology=rings", "consensus.topology='rings': must be one of"),
    ("csar_trainer", "agents.num_agents=0", "agents.num_agents=0: must be an integer >= 1"),
    ("dqn_suction", "optim.optimizer=adamw", "optim.optimizer='adamw': must be one of sgd"),
]


@pytest.mark.parametrize("example, override, message", CASES)
def test_bad_example_values_are_named_before_any_env_is_built(tmp_path, monkeypatch, example,
                                                                override, message):
    script = _load(example, SCRIPTS[example])
    built = []
    monkeypatch.setattr(script, "make_env", lambda *a, **kw: built.append(a))
    with pytest.raises(ConfigError) as err:
        script.main.__wrapped__(_smoke_cfg(example, override, f"run_dir={tmp_path}"))
    assert message in str(err.value)
    assert built == []


def test_negative_total_frames_exits_within_seconds(tmp_path):
    """The command of issue 27: it used to run forever (TorchRL reads -5 as "no limit")."""
    start = time.monotonic()
    proc = _launch(SCRIPTS["dqn_suction"], "--config-name", "config_smoke",
                   "collector.total_frames=-5", f"hydra.run.dir={tmp_path}", timeout=120)
    elapsed = time.monotonic() - start
    assert proc.returncode != 0
    assert "collector.total_frames=-5: must be an integer >= 1" in proc.stderr
    assert elapsed < 60  # imports only (~5 s idle); no env, collector or training
    assert not (tmp_path / "logs").exists() and not (tmp_path / "final_net.pt").exists()


@pytest.mark.parametrize("example", sorted(SCRIPTS))
@pytest.mark.parametrize("config, overrides", [("config", []), ("config", ["preset=smoke"]),
                                               ("config_smoke", [])])
def test_every_example_config_and_preset_is_valid(example, config, overrides):
    validate_recipe_config(example, _cfg(example, *overrides, config=config))


@pytest.mark.parametrize("example", EXAMPLE_SCHEMAS.names())
def test_every_example_integer_rule_has_an_upper_bound(example):
    def ints(key, spec):
        rules = getattr(spec, "rules", None)
        if rules is not None:  # a Kwargs section
            for sub, rule in rules.items():
                yield from ints(f"{key}.{sub}", rule)
        elif isinstance(spec, Int):
            yield key, spec

    assert [k for key, spec in EXAMPLE_SCHEMAS[example].items()
            for k, rule in ints(key, spec) if rule.hi is None] == []


def _cfg(example, *overrides, config="config"):
    with initialize_config_dir(config_dir=str(EXAMPLES / example), version_base=None):
        return compose(config, overrides=list(overrides))


def _smoke_cfg(example, *overrides):
    return _cfg(example, "preset=smoke", *overrides)


def test_each_dqnloss_reads_the_mixed_batchnorm_statistics():
    utils = _load("utils_csar", EXAMPLES / "csar_trainer" / "utils_csar.py")
    cfg = _smoke_cfg("csar_trainer")
    cpu = torch.device("cpu")
    env = utils.make_env(cfg, device=cpu)
    try:
        nets, actors, policy, _, mixer, hook, loss, _ = utils.make_agents(cfg, env, device=cpu)
        opt = torch.optim.SGD(loss.parameters(), lr=1e-4)
        hook.register_optimizer(opt)
        with torch.no_grad():
            batch = env.rollout(3, policy, break_when_any_done=False).transpose(0, 1)
        for a in actors:
            a.train()
        sum(loss(batch.contiguous()).values()).backward()  # BatchNorm stats move per agent
        opt.step()  # CTA: the hook mixes before the step
        assert hook.num_mixes == 1
        bn = [n.head[0] for n in nets]
        torch.testing.assert_close(bn[0].running_mean, bn[1].running_mean)  # mixed
        for k, dqn in enumerate(loss.losses):
            seen = [v for key, v in dqn.value_network_params.items(True, True)
                    if key[-1] == "running_mean" and v.shape == bn[k].running_mean.shape]
            assert any(torch.equal(v, bn[k].running_mean) for v in seen), k
    finally:
        env.close()


def test_l2_loss_on_unscaled_rewards_warns_and_bad_scales_raise():
    utils = _load("utils_dqn", EXAMPLES / "dqn_suction" / "utils_dqn.py")
    with pytest.warns(UserWarning, match="smooth_l1.*reward_scale=0.0005"):
        utils.check_loss_scale("l2", 1.0, 2000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        utils.check_loss_scale("l2", 5e-4, 2000.0)  # 2000 -> 1: fine
        utils.check_loss_scale("smooth_l1", 1.0, 2000.0)  # Huber: linear beyond |delta| = 1
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="reward_scale"):
            utils.check_loss_scale("smooth_l1", bad, 2000.0)
    cfg = _smoke_cfg("dqn_suction")  # the recipe's own loss and scale pass the check
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        utils.check_loss_scale(cfg.loss.loss_function, cfg.loss.reward_scale, 2000.0)

"""The CartPole example: M stock TorchRL DQN agents with consensus added in a few lines."""

import importlib.util
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "consensus_cartpole.py"
CONFIG_DIR = ROOT / "recipes" / "config" / "consensus_cartpole"


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("consensus_cartpole", RECIPE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # the recipe defines a dataclass
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def smoke_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=["preset=smoke", *overrides])


def test_presets_compose():
    cfg = smoke_cfg()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        full = compose(config_name="config")
    assert cfg.agents.num_agents >= 2 and full.agents.num_agents >= 2  # something to mix
    assert cfg.collector.total_frames < full.collector.total_frames  # smoke: a shorter run


@pytest.mark.parametrize("order", ["cta", "atc"])
def test_cartpole_agents_get_mixed(recipe, order):
    out = recipe.train(smoke_cfg(f"consensus.order={order}", "consensus.topology=complete"))
    agents, mixer = out["agents"], out["mixer"]
    # 120 frames / 10 per batch = 12 iterations; updates start at 40 frames -> 9 updates
    assert out["num_updates"] == 9 and out["num_mixes"] == 9 and mixer.num_mixes == 9
    mixer.verify([a.loss for a in agents])  # every stock DQNLoss reads the mixed tensors
    # the loss modules and optimizers train the very Parameter objects that get mixed
    for agent in agents:
        weights = list(agent.model.parameters())
        held = list(agent.loss.value_network_params.values(True, True))
        assert all(any(h is w for h in held) for w in weights)
        opt_params = [p for g in agent.optimizer.param_groups for p in g["params"]]
        assert all(any(p is w for p in opt_params) for w in weights)
    # differently seeded agents start apart; complete-graph mixing pulls them together
    assert out["initial_disagreement"] > 1.0
    assert out["final_disagreement"] < 0.05 * out["initial_disagreement"]
    if order == "atc":  # ATC mixes last: the agents end identical
        p = [list(a.model.parameters()) for a in agents]
        for q0, q1 in zip(p[0], p[1], strict=True):
            torch.testing.assert_close(q0, q1)
    # one greedy evaluation per agent, each a real CartPole-v1 return (1..500 per episode)
    assert len(out["eval_reward"]) == len(agents)
    assert all(1.0 <= r <= 500.0 for r in out["eval_reward"])


def test_cartpole_without_consensus_stays_apart(recipe):
    out = recipe.train(smoke_cfg("consensus.enabled=false", "agents.num_agents=2"))
    assert out["num_mixes"] == 0 and out["mixer"] is None
    p0, p1 = (list(a.model.parameters()) for a in out["agents"])
    assert not torch.allclose(p0[0], p1[0])

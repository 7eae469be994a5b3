"""Frozen greedy evaluation: statistics, held-out seeds, retries, loading a run, the hook."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from csar_torchrl.envs import SimUR5Env
from csar_torchrl.experiments import train
from csar_torchrl.experiments.frozen_eval import (
    FrozenEvalHook,
    evaluate_cells,
    format_table,
    kept_policy_steps,
    load_final_agent_state,
    load_policy,
    policy_path,
)
from csar_torchrl.experiments.recipe_config import compose_recipe_config
from csar_torchrl.modules import DepthHeuristicPolicy, SealFilter, SuctionNet
from csar_torchrl.training import (
    AgentConfig,
    PixelDQNAgent,
    derive_seed,
    load_checkpoint,
    save_checkpoint,
)
from csar_torchrl.training.evaluate import (
    HELDOUT_SEED_BASE,
    GroundTruthOracle,
    cell_ground_truth,
    evaluate_policy,
    heldout_scene_seeds,
    is_heldout_seed,
    make_baselines,
    wilson_interval,
)
from tests.fake_backend import FakeCubeBackend, fake_suction_env

REPO = Path(__file__).resolve().parents[2]
CSAR_CONFIG = REPO / "recipes" / "config" / "csar"
FAKE_SIM, FAKE_REAL = "tests.fake_backend.fake_sim_env", "tests.fake_backend.fake_real_env"
SIM32 = dict(heightmap_size=32, heightmap_resolution=0.014, camera="orthographic",
             motion="kinematic", num_objects=4)


def test_wilson_interval_matches_the_closed_form_and_edges():
    # Wilson (1927) score interval, z = 1.96: 80/100 -> [0.7112, 0.8666]; 5/20 -> [0.1119, 0.4687]
    assert wilson_interval(80, 100) == pytest.approx((0.71122, 0.86664), abs=1e-4)
    assert wilson_interval(5, 20) == pytest.approx((0.11186, 0.46870), abs=1e-4)
    lo, hi = wilson_interval(100, 100)
    assert hi == 1.0 and 0.96 < lo < 0.97  # never the degenerate [1, 1] of the Wald interval
    assert wilson_interval(0, 100)[0] == 0.0
    for bad in ((1, 0), (5, 4), (-1, 4)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)


def test_heldout_seeds_are_disjoint_from_every_training_seed():
    train_seeds = {derive_seed(s, i, k) for s in range(5) for i in range(5)
                   for k in range(0, 1001, 50)}
    train_seeds |= {derive_seed(s, i, it, 1_000_003 + a) for s in range(3) for i in range(4)
                    for it in range(50) for a in range(3)}  # the loop's fault recoveries
    assert max(train_seeds) < HELDOUT_SEED_BASE
    streams = [heldout_scene_seeds(200, stream=s) for s in range(3)]
    assert all(is_heldout_seed(x) for st in streams for x in st)
    assert not train_seeds & set().union(*map(set, streams))
    assert len(set().union(*map(set, streams))) == 600  # streams never overlap either


class _SeedLog(FakeCubeBackend):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.seeds: list[int] = []

    def seed(self, seed):
        self.seeds.append(int(seed))
        super().seed(seed)


def test_evaluation_never_runs_on_a_training_scene():
    """The old evaluate_greedy (removed) seeded its env with derive_seed(seed, 0, 0): the first
    scene robot 0 trains on."""
    env = fake_suction_env(16, backend=_SeedLog)
    agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=16, lite_width=4),
                          action_spec=env.action_spec)
    out = evaluate_policy(agent, env, num_scenes=2, picks_per_scene=4)
    seeds = env.backend.seeds
    assert out.num_picks == 8 and seeds
    assert derive_seed(0, 0, 0) not in seeds and all(is_heldout_seed(s) for s in seeds)
    with pytest.raises(ValueError, match="may be training seeds"):
        evaluate_policy(agent, env, seeds=[derive_seed(0, 0, 0)])


class _Fixed:
    """A greedy policy stuck on one pixel."""

    def __init__(self, action):
        self.action = action

    def __call__(self, td):
        td["action"] = torch.tensor(self.action)
        return td


def test_retry_rate_counts_repeated_failed_pixels_and_scenes_give_the_spread():
    env = fake_suction_env(16, num_objects=1, cube_px=2, max_steps=50)
    res = evaluate_policy(_Fixed(0), env, num_scenes=4, picks_per_scene=5)
    s = res.summary()
    assert s["num_picks"] == 20 and s["num_scenes"] == 4
    fails = 20 - s["successes"]
    assert fails >= 15  # a 2x2 cube rarely sits on pixel 0
    # every failure after the first in a scene (until a success) repeats pixel 0
    assert s["retries"] >= fails - 4 and s["retry_share"] == s["retries"] / fails
    lo, hi = s["wilson95"]
    assert lo <= s["success"] <= hi
    assert s["scene_min"] <= s["scene_mean"] <= s["scene_max"]
    # the same seeds give the same scenes, whatever the policy
    again = evaluate_policy(_Fixed(0), env, num_scenes=4, picks_per_scene=5)
    assert [r.success for r in again.records] == [r.success for r in res.records]


def test_oracle_and_heuristic_on_the_same_sim_scenes():
    env = SimUR5Env(**SIM32)
    try:
        oracle = evaluate_policy(GroundTruthOracle(env), env, num_scenes=3, picks_per_scene=3)
        heur = evaluate_policy(DepthHeuristicPolicy(), env, num_scenes=3, picks_per_scene=3)
        assert oracle.success_rate == 1.0 and oracle.summary()["retries"] == 0
        assert heur.success_rate >= 0.75
        assert oracle.per_scene().keys() == heur.per_scene().keys()
        # ground truth splits the failures: a random pixel mostly misses the objects
        rnd = evaluate_policy(make_baselines(("random",))["random"](env), env, num_scenes=2,
                              picks_per_scene=4, ground_truth=True).summary()
        parts = ("failures_off_object", "failures_unsealable_on_object", "failures_sealable")
        assert sum(rnd[k] for k in parts) == rnd["num_picks"] - rnd["successes"]
        assert rnd["failures_off_object"] >= 4
        truth = evaluate_policy(GroundTruthOracle(env), env, num_scenes=1, picks_per_scene=2,
                                ground_truth=True)
        assert all(r.sealable and r.on_object for r in truth.records)
        # each object's top cells: disjoint, inside the on-object cells, named by kind
        tops = cell_ground_truth(env).object_tops()
        assert len(tops) >= 2 and {kind for kind, _ in tops.values()} <= {"cube"}
        masks = np.stack([m for _, m in tops.values()])
        assert masks.sum(0).max() == 1
        assert np.array_equal(masks.any(0), cell_ground_truth(env).on_object())
    finally:
        env.close()
    with pytest.raises(ValueError, match="needs a simulated cell"):
        GroundTruthOracle(fake_suction_env(16))


def _fake_run(tmp_path: Path) -> tuple[Path, PixelDQNAgent]:
    """A finished sim_to_real run folder: config.yaml + final.pt, as train() writes them."""
    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "strategy=sim_to_real"])
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    torch.manual_seed(1)
    from hydra.utils import instantiate

    agent = PixelDQNAgent(instantiate(cfg.net), action_spec=SimUR5Env(**SIM32).action_spec)
    agent.net.train()
    with torch.no_grad():  # BatchNorm statistics away from their init, as after training
        agent.net(torch.randint(0, 255, (4, 3, 32, 32), dtype=torch.uint8),
                  torch.rand(4, 1, 32, 32) * 0.06)
    save_checkpoint(run / "final.pt", {"agents": [agent.state_dict()], "names": ["real"],
                                       "agent_of_env": [0], "main": "real",
                                       "strategy": "sim_to_real"})
    return run, agent


def test_load_policy_deploys_the_greedy_agent_and_the_cells_smoke(tmp_path):
    run, agent = _fake_run(tmp_path)
    actor = load_policy(run, "real")
    assert not actor.training
    env = SimUR5Env(**SIM32)
    try:
        td = env.reset()
        greedy = agent.act(td.clone(), explore=False)
        a_actor = int(actor(td.clone())["action"])
        # the same greedy pick up to exact ties of the map (the agent acts through its
        # BatchNorm-folded copy: ~1e-8 apart)
        q = greedy["action_value"].flatten()
        assert int(greedy["action"]) == a_actor or float(q[a_actor]) >= float(q.max()) - 1e-6
    finally:
        env.close()
    with pytest.raises(ValueError, match="no 'sim0'"):
        load_policy(run, "sim0")
    with pytest.raises(ValueError, match="kept no averaged network"):
        load_policy(run, "real", averaged=True)
    cfg = OmegaConf.load(run / "config.yaml")
    res = evaluate_cells({"learned": actor, **make_baselines(("random", "heuristic"))}, cfg,
                         robots=("sim",), object_sets=("cubes", "novel"), num_scenes=2,
                         picks_per_scene=2)
    assert set(res) == {"learned", "random", "heuristic"}
    assert all(set(row) == {"sim/cubes", "sim/novel"} for row in res.values())
    assert all(row["sim/cubes"]["num_picks"] == 4 for row in res.values())
    table = format_table(res)
    assert table.splitlines()[0] == "| policy | sim/cubes | sim/novel |" and "heuristic" in table


def _standin_cfg(tmp_path):
    return compose_recipe_config(CSAR_CONFIG, ["preset=smoke",
        f"env.sim._target_={FAKE_SIM}", "+env.sim.cube_px=10", f"env.real._target_={FAKE_REAL}",
        "+env.real.cube_px=10", "pretrain.level=null", "total_steps=6", "checkpoint.every=3",
        "num_sim=1", "logger.backend=none", f"runs_root={tmp_path}"])


def test_frozen_eval_hook_during_training_leaves_training_unchanged(tmp_path):
    cfg = _standin_cfg(tmp_path)
    plain = train(cfg, strategy="sim_and_real", run_dir=tmp_path / "plain", total_steps=6,
                  seed=0)
    hook = FrozenEvalHook(cfg, run_dir=tmp_path / "hooked", every=3, total_steps=6,
                          robots=["real", "sim0"], cells=["real"], object_sets=["cubes"],
                          num_scenes=2, picks_per_scene=2)
    hooked = train(cfg, strategy="sim_and_real", run_dir=tmp_path / "hooked", total_steps=6,
                   seed=0, eval_hook=hook)
    assert hooked["param_checksum"] == plain["param_checksum"]
    assert hooked["history"] == plain["history"]
    fe = json.loads((tmp_path / "hooked" / "frozen_eval.json").read_text())
    assert [e["step"] for e in fe["history"]["real"]] == [3, 6]
    assert fe["history"]["real"][0]["cells"]["real/cubes"]["num_picks"] == 4
    assert set(hooked["frozen_eval"]["steps_to_threshold"]) == {"real", "sim0"}
    assert (tmp_path / "hooked" / "plots" / "frozen_vs_online.png").stat().st_size > 1000
    with pytest.raises(ValueError, match=">= 1 step"):
        FrozenEvalHook(cfg, run_dir=tmp_path, every=0, total_steps=6)


def test_real_agent_overrides_reach_the_real_robots_agent_alone(tmp_path):
    cfg = _standin_cfg(tmp_path)
    cfg.agent.explore_local_fraction = 1.0
    cfg.real_agent = {"explore_local_fraction": 0.0, "eps_end": 0.2}
    seen = {}

    class Hook:  # a frozen-eval hook's interface, noting each robot's agent
        def __call__(self, *, step, loop, tracker):
            seen.update({n: loop.agents[a] for n, a in zip(loop.names, loop.agent_of_env,
                                                           strict=True)})
            return {}

        def summary(self):
            return {}

    train(cfg, strategy="sim_and_real", run_dir=tmp_path / "run", total_steps=1, seed=0,
          eval_hook=Hook())
    assert set(seen) == {"sim0", "real"}
    assert seen["sim0"].config.explore_local_fraction == 1.0
    assert seen["real"].config.explore_local_fraction == 0.0
    assert seen["real"].config.eps_end == 0.2
    assert seen["sim0"].config.eps_end == cfg.agent.eps_end
    # the one agent of sim_to_real is the real robot's; shared_replay's is shared with sims
    for strategy, real_own in (("sim_to_real", True), ("shared_replay", False)):
        seen.clear()
        train(cfg, strategy=strategy, run_dir=tmp_path / strategy, total_steps=1, seed=0,
              eval_hook=Hook())
        assert len({id(a) for a in seen.values()}) == 1
        assert (seen["real"].config.eps_end == 0.2) is real_own


def test_policy_module_is_put_in_eval_mode_and_restored():
    env = fake_suction_env(16)
    net = SuctionNet("lite", heightmap_size=16, lite_width=4)
    from csar_torchrl.modules import make_q_actor

    actor = make_q_actor(net, action_spec=env.action_spec).train()
    before = {k: v.clone() for k, v in net.state_dict().items() if "running" in k}
    evaluate_policy(actor, env, num_scenes=2, picks_per_scene=2)
    assert actor.training
    after = {k: v for k, v in net.state_dict().items() if "running" in k}
    assert all(torch.equal(before[k], after[k]) for k in before)  # frozen: no BN updates
    assert np.isfinite(evaluate_policy(actor, env, num_scenes=1).success_rate)
    assert TensorDict  # imported for the policies' TensorDict contract


class _Ramp(torch.nn.Module):
    """Scores fall with the distance from pixel (0, 0): greedy always picks pixel 0."""

    def forward(self, td):
        n = td["depth_heightmap"].shape[-1]
        i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        td["action_value"] = -(i**2 + j**2).float().flatten()
        td["action"] = td["action_value"].argmax()
        return td


def test_failure_memory_never_repicks_near_a_failed_pixel_until_the_scene_changes():
    env = fake_suction_env(16, num_objects=1, cube_px=2, max_steps=50)
    plain = evaluate_policy(_Ramp(), env, num_scenes=4, picks_per_scene=5).summary()
    assert plain["retries"] >= 10
    res = evaluate_policy(_Ramp(), env, num_scenes=4, picks_per_scene=5, avoid_failed_radius=2)
    assert res.summary()["retries"] == 0
    by_scene: dict[int, list] = {}
    for r in res.records:
        by_scene.setdefault(r.scene, []).append(r)
    for picks in by_scene.values():
        failed = []
        for r in picks:
            assert all((r.pixel[0] - i) ** 2 + (r.pixel[1] - j) ** 2 > 4 for i, j in failed)
            failed = [] if r.success else failed + [r.pixel]
    # r = 0.5 bans the failed pixel alone: the next greedy pick is its best neighbour
    res = evaluate_policy(_Ramp(), env, num_scenes=4, picks_per_scene=5,
                          avoid_failed_radius=0.5)
    first_fails = [r for r in res.records if r.pick == 0 and not r.success]
    assert first_fails and res.summary()["retries"] == 0
    for r in first_fails:
        nxt = next(x for x in res.records if x.scene == r.scene and x.pick == 1)
        assert nxt.pixel in ((0, 1), (1, 0))
    # the heuristic writes its scores, so the memory applies to it too
    td = DepthHeuristicPolicy()(TensorDict(depth_heightmap=torch.zeros(1, 8, 8)))
    assert td["action_value"].shape == (64,) and int(td["action"]) == 4 * 8 + 4


def test_eval_env_of_a_cell_under_a_struct_config():
    """Hydra hands recipes struct configs: adding env.<kind>.object_set must still work."""
    from csar_torchrl.experiments.frozen_eval import make_eval_env

    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "~env.sim.object_set"])
    assert OmegaConf.is_struct(cfg) and "object_set" not in cfg.env.sim  # as env.real has none
    env = make_eval_env(cfg, "sim", "novel")
    try:
        assert env.backend.object_set == "novel"
    finally:
        env.close()
    assert "object_set" not in cfg.env.sim  # the run's config is not modified


def test_sim_eval_cells_keep_the_sims_own_sizes_under_footprint_randomization():
    from csar_torchrl.experiments.frozen_eval import make_eval_env

    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "+env.sim.footprint_scale=[1.0,1.5]",
                                              "env.sim.object_size=0.065"])
    env = make_eval_env(cfg, "sim", "novel")
    try:  # the held-out scenes (and the baselines') do not follow a training randomization
        assert env.backend.footprint_scale == (1.0, 1.0)
        assert env.backend.object_size == 0.05  # nor the training cubes' size
    finally:
        env.close()
    assert list(cfg.env.sim.footprint_scale) == [1.0, 1.5]  # training keeps its draws


def test_sim_eval_cells_drop_the_sims_privileged_reward_map():
    from csar_torchrl.experiments.frozen_eval import make_eval_env

    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "+env.sim.reward_map=true"])
    env = make_eval_env(cfg, "sim", "cubes")
    try:  # evaluation needs no ground-truth labels (and does not pay their ray casts)
        assert not env.use_reward_map and "reward_map" not in env.reset().keys()
    finally:
        env.close()
    assert cfg.env.sim.reward_map is True


def test_load_policy_deploys_the_averaged_network_where_the_run_kept_one(tmp_path):
    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "strategy=sim_to_real"])
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    from hydra.utils import instantiate

    torch.manual_seed(2)
    agent = PixelDQNAgent(instantiate(cfg.net), action_spec=SimUR5Env(**SIM32).action_spec,
                          config=AgentConfig(average_decay=0.5))
    agent.averaged_net.update_parameters(agent.net)
    with torch.no_grad():  # the last weights move away from the average
        for p in agent.net.parameters():
            p.add_(torch.randn_like(p))
    save_checkpoint(run / "final.pt", {"agents": [agent.state_dict()], "names": ["real"],
                                       "agent_of_env": [0], "main": "real",
                                       "strategy": "sim_to_real"})
    env = SimUR5Env(**SIM32)
    try:
        td = env.reset()
        q_avg = load_policy(run, "real")(td.clone())["action_value"]
        q_last = load_policy(run, "real", averaged=False)(td.clone())["action_value"]
        torch.testing.assert_close(q_avg, agent.deployed_actor()(td.clone())["action_value"])
        torch.testing.assert_close(q_last, agent.net.eval()(td["color_heightmap"][None],
                                                            td["depth_heightmap"][None]).flatten())
        assert not torch.allclose(q_avg, q_last)
        q_d4 = load_policy(run, "real", d4_average=True)(td.clone())["action_value"]
        turned = td.clone()  # the D4-averaged Q-map turns with the scene
        for key in ("color_heightmap", "depth_heightmap"):
            turned[key] = torch.rot90(td[key], 1, (-2, -1))
        q_d4_turned = load_policy(run, "real", d4_average=True)(turned)["action_value"]
        torch.testing.assert_close(torch.rot90(q_d4.view(32, 32), 1, (0, 1)),
                                   q_d4_turned.view(32, 32), atol=1e-5, rtol=1e-5)
        assert not torch.allclose(q_d4, q_avg)
        q_min = load_policy(run, "real", q_filter=3)(td.clone())["action_value"]
        q_min_ref = -torch.nn.functional.max_pool2d(  # 3x3 minimum, edges replicated
            torch.nn.functional.pad(-q_avg.view(1, 1, 32, 32), (1, 1, 1, 1), mode="replicate"),
            3, stride=1)
        torch.testing.assert_close(q_min, q_min_ref.flatten())
        q_mean = load_policy(run, "real", q_filter=3, q_filter_mode="mean")(td.clone())
        assert not torch.allclose(q_mean["action_value"], q_min)
        sealed = load_policy(run, "real", seal_rim_radius=0.01)(td.clone())
        room = SealFilter(None, rim_radius=0.01, heightmap_resolution=float(
            cfg.env.real.heightmap_resolution)).room(td["depth_heightmap"]).flatten()
        kept = sealed["action_value"] > sealed["action_value"].min()
        assert 0 < int(kept.sum()) < kept.numel() and (room[kept] >= 0.01).all()
        torch.testing.assert_close(sealed["action_value"][kept], q_avg[kept])
        assert room[sealed["action"]] >= 0.01 and int(sealed["action"]) == int(
            torch.where(kept, q_avg, -torch.inf).argmax())
    finally:
        env.close()


def test_pretrain_env_sim_overrides_the_pretraining_scenes_alone(tmp_path):
    from csar_torchrl.experiments.pretrain import pretrain_key, pretrain_spec

    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke"])
    OmegaConf.set_struct(cfg, True)  # as hydra hands it over
    cfg.pretrain.net = {}
    assert cfg.pretrain.env_sim.object_set == cfg.env.sim.object_set  # smoke: a no-op override
    key = pretrain_key(cfg)
    cfg.pretrain.env_sim = {}
    assert pretrain_key(cfg) == key  # a no-op override is no override
    cfg.pretrain.env_sim = {"object_set": "cubes", "footprint_scale": None}  # null, absent key
    cfg.pretrain.net = {"variant": "lite"}
    assert pretrain_key(cfg) == key
    cfg.pretrain.env_sim = {"object_set": "cubes+stepped", "footprint_scale": [1.0, 1.5]}
    pre = pretrain_spec(cfg)["env_sim"]
    assert pre["object_set"] == "cubes+stepped" and pre["footprint_scale"] == [1.0, 1.5]
    assert cfg.env.sim.object_set != "cubes+stepped"  # CSAR's sim agents keep env.sim
    assert "footprint_scale" not in cfg.env.sim
    assert pretrain_key(cfg) != key  # another pre-training, another cache


def test_a_null_pretrain_override_pretrains_on_the_cache_of_a_config_without_the_key():
    from csar_torchrl.experiments.pretrain import pretrain_key, pretrain_spec

    base = compose_recipe_config(CSAR_CONFIG, ["preset=smoke"])
    twin = compose_recipe_config(CSAR_CONFIG, ["preset=smoke",
        "+env.sim.seal.rim_radius=0.013", "+env.sim.footprint_scale=1.5",
        "+pretrain.env_sim.seal=null", "+pretrain.env_sim.footprint_scale=null"])
    OmegaConf.set_struct(twin, True)  # as hydra hands it over
    pre = pretrain_spec(twin)["env_sim"]  # the env's own defaults for the removed keys
    assert pre["seal"] is None and pre["footprint_scale"] == 1.0
    assert twin.env.sim.seal.rim_radius == 0.013  # CSAR's sim agents keep their cup
    assert pretrain_key(twin) == pretrain_key(base)  # the start without the keys, reused
    assert pretrain_key(compose_recipe_config(
        CSAR_CONFIG, ["preset=smoke", "+env.sim.seal.rim_radius=0.013"])
    ) != pretrain_key(base)  # without the null, the cup is part of the pre-training


def test_cell_rim_radius_reads_each_simulated_cells_cup_and_refuses_other_envs():
    from csar_torchrl.envs.real import RealUR5Env
    from csar_torchrl.envs.sim.suction import SealCheck
    from csar_torchrl.experiments.frozen_eval import cell_rim_radius

    for kwargs, rim in (({}, 0.010), ({"seal": SealCheck(rim_radius=0.012)}, 0.012)):
        env = SimUR5Env(**SIM32, **kwargs)
        try:
            assert cell_rim_radius(env) == pytest.approx(rim)
        finally:
            env.close()
    real = RealUR5Env.fast(num_objects=2, seed=0)
    try:  # the simulated real cell's strict cup (RealityGap.seal_check at scale 1)
        assert cell_rim_radius(real) == pytest.approx(0.013)
    finally:
        real.close()
    with pytest.raises(ValueError, match="seal_rim_radius=0.013"):
        cell_rim_radius(fake_suction_env())


def test_pretrain_window_sets_the_level_window_of_the_pretraining_alone():
    from csar_torchrl.experiments.pretrain import pretrain_key, pretrain_spec

    base = compose_recipe_config(CSAR_CONFIG, ["preset=smoke"])
    assert base.pretrain.window is None  # null: the level is measured over metrics.window
    assert pretrain_spec(base)["window"] == base.metrics.window
    wide = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "pretrain.window=50"])
    assert pretrain_spec(wide)["window"] == 50 and wide.metrics.window == base.metrics.window
    assert pretrain_key(wide) != pretrain_key(base)


def test_porous_cells_defeat_the_depth_heuristic_not_the_oracle():
    """With porous objects the cell is the same in depth; the oracle (ground truth) never picks
    one, the depth heuristic does and the summary counts those failures apart. Eval cells keep
    the run's porous fraction: it is what the cell is, not a training aid."""
    from csar_torchrl.experiments.frozen_eval import make_eval_env

    cfg = compose_recipe_config(CSAR_CONFIG, ["preset=smoke", "+env.sim.porous_fraction=0.5",
                                              "env.sim.num_objects=6"])
    env = make_eval_env(cfg, "sim", "cubes")
    try:
        assert env.backend.porous_fraction == 0.5
        kw = dict(num_scenes=4, picks_per_scene=3, ground_truth=True)
        oracle = evaluate_policy(GroundTruthOracle(env), env, **kw).summary()
        heur = evaluate_policy(DepthHeuristicPolicy(), env, **kw)
        s = heur.summary()
        assert oracle["success"] == 1.0 and oracle["failures_porous"] == 0
        assert s["failures_porous"] >= 1 and s["success"] < oracle["success"]
        porous_picks = [r for r in heur.records if r.porous]
        assert porous_picks and all(r.on_object and not r.sealable and not r.success
                                    for r in porous_picks)
    finally:
        env.close()


def test_the_frozen_curve_starts_at_step_0_keeps_each_policy_and_changes_nothing(tmp_path):
    cfg = _standin_cfg(tmp_path)
    plain = train(cfg, strategy="sim_and_real", run_dir=tmp_path / "plain", total_steps=6,
                  seed=0)
    run = tmp_path / "hooked"
    hook = FrozenEvalHook(cfg, run_dir=run, every=3, total_steps=6, robots=["real"],
                          cells=["real"], object_sets=["cubes"], final_object_sets=["novel"],
                          at_start=True, keep_policies=True, num_scenes=2, picks_per_scene=2)
    hooked = train(cfg, strategy="sim_and_real", run_dir=run, total_steps=6, seed=0,
                   eval_hook=hook)
    # the fingerprint: evaluating at 0 and keeping every policy leave training unchanged
    assert hooked["param_checksum"] == plain["param_checksum"]
    assert len(hooked["iteration_time_s"]) == 6 and min(hooked["iteration_time_s"]) > 0
    assert hooked["history"] == plain["history"]
    fe = json.loads((run / "frozen_eval.json").read_text())
    hist = fe["history"]["real"]
    assert [e["step"] for e in hist] == [0, 3, 6]
    assert [sorted(e["cells"]) for e in hist] == [["real/cubes"]] * 2 + [
        ["real/cubes", "real/novel"]]
    assert fe["start"]["real"] == {"real/cubes": hist[0]["cells"]["real/cubes"]["success"]}
    assert 0.0 <= fe["auc"]["real"]["real/cubes"] <= 1.0
    assert fe["auc"]["real"]["real/novel"] is None  # one point at the end: no curve
    assert kept_policy_steps(run, "real") == [0, 3, 6]
    OmegaConf.save(cfg, run / "config.yaml")
    start = load_checkpoint(policy_path(run, "real", 0))
    final = load_final_agent_state(run, "real")
    key = "averaged_net" if "averaged_net" in final else "net"
    assert all(torch.equal(v, final[key][k]) for k, v in
               load_checkpoint(policy_path(run, "real", 6))[key].items())
    assert not all(torch.equal(v, final[key][k]) for k, v in start[key].items()
                   if v.is_floating_point())
    for step in (0, 3, 6):
        assert not load_policy(run, "real", step=step).training
    with pytest.raises(FileNotFoundError, match=r"Kept steps: \[0, 3, 6\]"):
        load_policy(run, "real", step=4)


def test_a_pretrained_start_is_also_the_averaged_net_until_its_first_update():
    from csar_torchrl.training.pretrained import load_pretrained

    env = SimUR5Env(**SIM32)
    torch.manual_seed(0)
    donor = PixelDQNAgent(SuctionNet("lite", heightmap_size=32), action_spec=env.action_spec)
    torch.manual_seed(1)
    agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=32), action_spec=env.action_spec,
                          config=AgentConfig(average_decay=0.9))
    load_pretrained(agent, donor.state_dict())
    avg = agent.averaged_net.module.state_dict()
    assert all(torch.equal(avg[k], v) for k, v in donor.net.state_dict().items())
    env.close()


def test_frozen_pretraining_levels_measure_every_k_steps_and_leave_training_unchanged(tmp_path):
    import random

    import numpy as np

    from csar_torchrl.experiments.single_run import level_path

    cfg = _standin_cfg(tmp_path)
    calls = []

    def never(agent):  # consumes every RNG: the saver must restore them
        calls.append(agent.step)
        random.random(), np.random.rand(), torch.rand(3)
        return 0.0

    plain = train(cfg, strategy="sim_only", run_dir=tmp_path / "plain", total_steps=6, seed=0)
    measured = train(cfg, strategy="sim_only", run_dir=tmp_path / "m", total_steps=6, seed=0,
                     levels=[0.3], level_dir=tmp_path / "m", level_measure=never, level_every=2)
    assert measured["param_checksum"] == plain["param_checksum"]
    assert measured["levels_measured"] == [[2, 0.0], [4, 0.0], [6, 0.0]]
    assert measured["levels_reached"] == {} and len(calls) == 3

    rates = iter([0.1, 0.35, 0.9])
    run = tmp_path / "reach"
    out = train(cfg, strategy="sim_only", run_dir=run, total_steps=6, seed=0, levels=[0.3],
                level_dir=run, level_measure=lambda agent: next(rates), level_every=2)
    saved = load_checkpoint(level_path(run, 0.3))
    assert out["levels_reached"] == {"0.30": 4} and out["steps"] == 4  # stops at the level
    assert saved["measure"] == "frozen" and saved["success_rate"] == 0.35 and saved["step"] == 4


def test_a_frozen_pretraining_level_is_greedy_success_on_held_out_sim_scenes(tmp_path):
    from csar_torchrl.experiments.pretrain import (
        FrozenLevelMeasure,
        ensure_pretrained,
        pretrain_key,
        pretrain_spec,
    )

    cfg = _standin_cfg(tmp_path)
    cfg.pretrain.cache_dir = str(tmp_path / "cache")
    cfg.pretrain.max_steps = 4
    frozen = OmegaConf.merge(cfg, {"pretrain": {"level_measure": "frozen", "frozen": {
        "every": 2, "num_scenes": 2, "picks_per_scene": 2}}})
    # its own cache: a level that means another thing never reuses an online one
    assert pretrain_spec(frozen)["pretrain"]["level_measure"] == "frozen"
    assert pretrain_key(frozen) != pretrain_key(cfg)
    measure = FrozenLevelMeasure(frozen, num_scenes=2, picks_per_scene=2)
    agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=32, lite_stride=4),
                          action_spec=fake_suction_env(32).action_spec)
    rate = measure(agent)
    assert 0.0 <= rate <= 1.0 and measure(agent) == rate  # the same held-out scenes each time
    measure.close()
    try:
        state, info = ensure_pretrained(frozen, 0.05)
    except RuntimeError as err:  # the tiny run may not reach even 0.05: the message says so
        assert "frozen greedy success" in str(err)
    else:
        assert info["measure"] == "frozen" and info["success_rate"] >= 0.05
        assert info["step"] % 2 == 0


def test_the_frozen_hook_skips_a_robot_the_strategy_lacks(tmp_path):
    cfg = _standin_cfg(tmp_path)
    hook = FrozenEvalHook(cfg, run_dir=tmp_path / "s2r", every=2, total_steps=2,
                          robots=["real", "sim0"], cells=["real"], object_sets=["cubes"],
                          at_start=True, num_scenes=2, picks_per_scene=2)
    out = train(cfg, strategy="sim_to_real", run_dir=tmp_path / "s2r", total_steps=2, seed=0,
                eval_hook=hook)
    fe = json.loads((tmp_path / "s2r" / "frozen_eval.json").read_text())
    assert list(fe["history"]) == ["real"] and [e["step"] for e in fe["history"]["real"]] == [0, 2]
    assert set(out["frozen_eval"]["final"]) == {"real"}

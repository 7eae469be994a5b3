"""The application's config sections: one schema dataclass per section of the run recipes.

:class:`CSARConfig` is ``recipes/config/csar/config.yaml``: its sections are the library's
schemas (:class:`~csar_torchrl.training.AgentConfig`, the envs'
:class:`~csar_torchrl.envs.env_config.SimEnvConfig` / ``RealEnvConfig``, the net's
:class:`~csar_torchrl.modules.net_config.NetConfig`) and the application's, here
(:class:`ConsensusConfig`, :class:`PretrainConfig`, :class:`MetricsConfig`,
:class:`CheckpointConfig`, :class:`FrozenEvalConfig`, :class:`LoggerConfig`);
:class:`DistributedConfig` holds the distributed recipe's own keys, :class:`PretrainSimConfig`,
:class:`NovelObjectsConfig` and :class:`CartpoleConfig` are the other recipes',
:class:`ExampleConfig` the sota-style examples' (``recipes/examples/``). The values are
the recipe's yaml (fields default to :data:`~csar_torchrl.schema.REQUIRED`); the fields'
types and ``metadata`` (:mod:`csar_torchrl.schema`) are the rules the recipe validator
(:mod:`~csar_torchrl.experiments.config_validation`) checks: the one place each range and
choice is written.

Examples:
    >>> from csar_torchrl.experiments.config_rules import rules_of
    >>> rules_of(CheckpointConfig)["env_resync"].describe()
    'one of rebuild, reseed, never'
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from csar_torchrl.consensus import CONSENSUS_ORDERS
from csar_torchrl.envs.env_config import MAX_OBJECTS, RealEnvConfig, SimEnvConfig
from csar_torchrl.experiments.run_logger import LOGGER_BACKENDS
from csar_torchrl.modules.net_config import NetConfig
from csar_torchrl.schema import REQUIRED as R
from csar_torchrl.schema import SEED_MAX, option, seed_option, steps_option
from csar_torchrl.training.agent_config import MAX_BATCH_SIZE, MAX_REPLAY_CAPACITY, AgentConfig
from csar_torchrl.training.evaluate import HELDOUT_SEED_BASE, HELDOUT_STREAM_SIZE
from csar_torchrl.training.runner import ENV_RESYNC_MODES
from csar_torchrl.training.strategies import STRATEGIES
from csar_torchrl.training.topology import TOPOLOGIES

__all__ = [
    "BufferConfig", "CSARConfig", "CartpoleCollectorConfig", "CartpoleConfig",
    "CartpoleConsensusConfig", "CartpoleLossConfig", "CheckpointConfig", "CollectorConfig",
    "ConsensusConfig", "DistConfig", "DistributedConfig", "EVAL_OBJECT_SETS",
    "ExampleAgentsConfig", "ExampleConfig", "ExampleLoggerConfig", "FrozenEvalConfig",
    "FrozenLevelConfig", "LaunchConfig", "LoggerConfig", "LossConfig", "MAX_CARTPOLE_BATCH",
    "MAX_CHECKPOINTS_KEPT", "MAX_CONSENSUS_STEPS", "MAX_EVAL_PICKS", "MAX_EVAL_SCENES",
    "MAX_FRAMES", "MAX_NUM_SIM", "MAX_PICKS_PER_SCENE", "MAX_THREADS", "MetricsConfig",
    "NovelObjectsConfig", "OptimConfig", "PRETRAIN_SIM_OBJECT_SETS", "PretrainConfig",
    "PretrainSimConfig", "PretrainSimEnvConfig", "PretrainSimLoggerConfig", "TrainConfig",
]

#: simulated agents: each is a PyBullet env, a net and a replay of its own (paper: up to 4)
MAX_NUM_SIM = 64
#: torch threads: more than the cores of any machine here only oversubscribes them
MAX_THREADS = 256
#: checkpoints kept: each one dumps every agent's whole replay
MAX_CHECKPOINTS_KEPT = 100
#: frozen-eval scenes per cell and picks per scene (100 x 5 = 500 picks a cell, x cells x sets)
MAX_EVAL_SCENES = 10_000
MAX_PICKS_PER_SCENE = MAX_OBJECTS
#: consensus rounds per mix (each is one all-reduce over every parameter)
MAX_CONSENSUS_STEPS = 1_000
#: object sets a frozen evaluation cell can hold
EVAL_OBJECT_SETS = ("cubes", "cylinders", "novel", "mixed", "unseen")
#: the last held-out stream whose scene seeds (``2**31 + stream * 10**6 + k``, see
#: :func:`~csar_torchrl.training.evaluate.heldout_scene_seeds`) all stay <= ``SEED_MAX``
_MAX_SEED_STREAM = (SEED_MAX + 1 - HELDOUT_SEED_BASE) // HELDOUT_STREAM_SIZE - 1
_FRACTION = {"range": (0, 1), "lo_open": True}
_STREAM = {"range": (0, _MAX_SEED_STREAM), "doc": "held-out scene seeds stay below 2**32"}


def _section(cls: type, **meta: Any) -> Any:
    return field(default_factory=cls, metadata=meta)


@dataclass
class ConsensusConfig:
    """``consensus``: the graph, its weights and when the agents mix."""

    topology: str = option(R, choices=TOPOLOGIES)
    weights: str = option(R, choices=("metropolis", "max_degree"))
    center_self_weight: float | None = option(R, range=(0, 1), lo_open=True, hi_open=True,
                                              doc="the star centre's (real robot's) own weight")
    order: str = option(R, choices=CONSENSUS_ORDERS)
    include_buffers: bool = option(R)
    every: int = steps_option(R, doc="mix every k iterations")
    steps: int = option(R, range=(1, MAX_CONSENSUS_STEPS), doc="consensus rounds per mix")


@dataclass
class FrozenLevelConfig:
    """``pretrain.frozen``: the frozen greedy measurement of a pre-training level."""

    every: int = steps_option(R, doc="steps between two frozen level measurements")
    object_set: str = option(R, choices=EVAL_OBJECT_SETS)
    num_scenes: int = option(R, range=(1, MAX_EVAL_SCENES))
    picks_per_scene: int = option(R, range=(1, MAX_PICKS_PER_SCENE))
    seed_stream: int = option(R, **_STREAM)


@dataclass
class PretrainConfig:
    """``pretrain``: the cached sim pre-training the CSAR agents start from."""

    level: float | None = option(R, **_FRACTION, doc="sim success to pre-train to")
    levels: list[float] = option(R, items=_FRACTION)
    max_steps: int = steps_option(R)
    window: int | None = steps_option(R, doc="picks the pre-training level is measured over")
    seed: int = seed_option(R)
    level_measure: str = option(R, choices=("online", "frozen"),
                                doc="windowed online success, or frozen greedy success on "
                                    "held-out sim scenes")
    frozen: FrozenLevelConfig = _section(FrozenLevelConfig)
    agent: AgentConfig = _section(AgentConfig, target="self")
    env_sim: SimEnvConfig = _section(SimEnvConfig, target="_target_")
    net: NetConfig = _section(NetConfig, target="csar_torchrl.modules.SuctionNet")
    cache_dir: str = option(R)


@dataclass
class MetricsConfig:
    """``metrics``: the windowed success and its threshold."""

    window: int = steps_option(R, doc="attempts in the windowed success")
    threshold: float = option(R, **_FRACTION, doc="steps-to-threshold level")
    disagreement_every: int = steps_option(R, lo=0)


@dataclass
class CheckpointConfig:
    """``checkpoint``: the period, how many are kept and how the envs resync at each."""

    every: int = steps_option(R, doc="checkpoint and deterministic env reset period, steps")
    keep: int = option(R, range=(1, MAX_CHECKPOINTS_KEPT))
    env_resync: str = option(R, choices=ENV_RESYNC_MODES,
                             doc="rebuild or reseed the envs at checkpoints (exact resume), or "
                                 "never (a physical robot)")
    clean_on_finish: bool = option(R)


@dataclass
class FrozenEvalConfig:
    """``frozen_eval``: frozen greedy evaluation during training (docs/evaluation.md)."""

    every: int = steps_option(R, lo=0, doc="evaluation period, steps (0: off)")
    robots: list[str] = option(R)
    cells: list[str] = option(R, items={"choices": ("sim", "real")})
    object_sets: list[str] = option(R, items={"choices": EVAL_OBJECT_SETS})
    final_object_sets: list[str] = option(R, items={"choices": EVAL_OBJECT_SETS},
                                          doc="evaluated at the last step only")
    at_start: bool = option(R, doc="also evaluate the start, at step 0")
    keep_policies: bool = option(R, doc="keep each evaluated policy (policies/)")
    num_scenes: int = option(R, range=(1, MAX_EVAL_SCENES))
    picks_per_scene: int = option(R, range=(1, MAX_PICKS_PER_SCENE))
    seed_stream: int = option(R, **_STREAM)


@dataclass
class LoggerConfig:
    """``logger``: the run's logger (torchrl's csv / tensorboard / wandb)."""

    backend: str = option(R, choices=LOGGER_BACKENDS)
    exp_name: str = option(R)
    project_name: str | None = option(R, doc="W&B project")
    group_name: str | None = option(R, doc="W&B group")
    mode: str = option(R, choices=("online", "offline", "disabled"), doc="W&B mode")


@dataclass
class EnvSections:
    """``env``: the simulated robots' env and the real robot's."""

    sim: SimEnvConfig = _section(SimEnvConfig, target="_target_")
    real: RealEnvConfig = _section(RealEnvConfig, target="_target_")


@dataclass
class CSARConfig:
    """``recipes/config/csar/config.yaml``: a strategy run with its pre-training."""

    seed: int = seed_option(R)
    num_threads: int = option(R, range=(1, MAX_THREADS), doc="torch threads")
    strategy: str = option(R, choices=STRATEGIES)
    num_sim: int = option(R, range=(0, MAX_NUM_SIM), doc="simulated agents")
    total_steps: int = steps_option(R, lo=0, doc="CSAR iterations")
    parallel_envs: bool = option(R)
    env: EnvSections = _section(EnvSections)
    net: NetConfig = _section(NetConfig, target="_target_")
    agent: AgentConfig = _section(AgentConfig, target="self")
    real_agent: AgentConfig = _section(AgentConfig, target="self")
    consensus: ConsensusConfig = _section(ConsensusConfig)
    pretrain: PretrainConfig = _section(PretrainConfig)
    metrics: MetricsConfig = _section(MetricsConfig)
    checkpoint: CheckpointConfig = _section(CheckpointConfig)
    frozen_eval: FrozenEvalConfig = _section(FrozenEvalConfig)
    logger: LoggerConfig = _section(LoggerConfig)
    runs_root: str = option(R)
    run_dir: str | None = option(R)
    resume: bool = option(R)
    resume_allow_changes: list[str] = option(R, doc="keys that may differ on resume")
    callbacks: list[dict] = option(R, items={"kind": "hydra_node"},
                                   doc="runner ops, see csar_torchrl.training.runner")
    overwrite: bool = option(R, doc="start over in a run_dir that holds a run")
    progress: bool = option(R)


@dataclass
class DistConfig:
    """``dist`` (csar_distributed): the process group."""

    backend: str = option(R, choices=("auto", "gloo", "nccl"))
    timeout_s: float = option(R, range=(0, None), lo_open=True)
    init_timeout_s: float = option(R, range=(0, None), lo_open=True)
    master_addr: str | None = option(R)
    master_port: int | None = option(R, range=(1, 65535))
    interface: str | None = option(R)
    degraded: bool = option(R)
    degraded_grace_s: float = option(R, range=(0, None))
    allow_exposed_store: bool = option(R)


@dataclass
class LaunchConfig:
    """``launch`` (csar_distributed): ranks started by the one-machine launcher."""

    nproc: int | None = option(R, range=(1, MAX_NUM_SIM + 1),
                               doc="ranks started on 127.0.0.1 by this command")


@dataclass
class DistributedConfig:
    """``recipes/config/csar_distributed/config.yaml``'s own keys; the others are
    :class:`CSARConfig`'s (less the one-process ones, config_validation)."""

    real_rank: int | None = option(R, range=(0, MAX_NUM_SIM))
    real_host: str | None = option(R)
    device: str = option(R)
    log_every: int = steps_option(R)
    launch: LaunchConfig = _section(LaunchConfig)
    dist: DistConfig = _section(DistConfig)

# ---------------------------------------------------------------------------- the examples
# recipes/examples/<name>/config.yaml: TorchRL sota-style sections (collector, buffer, optim,
# loss, logger) over the envs' and the net's schemas; ExampleConfig holds the keys of both
# examples, each example's schema drops the other's (config_validation).


@dataclass
class CollectorConfig:
    """``collector`` (examples): frames and exploration."""

    total_frames: int = steps_option(R, doc="frames (picks) to collect")
    frames_per_batch: int = steps_option(R)
    init_random_frames: int = steps_option(R, lo=0)
    eps_start: float = option(R, range=(0, 1), doc="initial exploration rate")
    eps_end: float = option(R, range=(0, 1), doc="final exploration rate")
    annealing_frames: int = steps_option(R)


@dataclass
class BufferConfig:
    """``buffer`` (examples): the replay."""

    buffer_size: int = option(R, range=(1, MAX_REPLAY_CAPACITY),
                              doc="replay elements, all allocated")
    batch_size: int = option(R, range=(1, MAX_BATCH_SIZE),
                             doc="replayed elements per optimizer step")
    prioritized: bool = option(R)


@dataclass
class OptimConfig:
    """``optim`` (examples): the optimizer."""

    optimizer: str = option(R, choices=("sgd", "adam"))
    lr: float = option(R, range=(0, None), lo_open=True, doc="learning rate")
    momentum: float = option(R, range=(0, 1), hi_open=True)
    max_grad_norm: float = option(R, range=(0, None), lo_open=True)


@dataclass
class LossConfig:
    """``loss`` (examples): the DQN loss and its target updates."""

    gamma: float = option(R, range=(0, 1), doc="discount factor")
    loss_function: str = option(R, choices=("smooth_l1", "l2", "l1"))
    reward_scale: float = option(R, range=(0, None), lo_open=True)
    hard_update_every: int = steps_option(R, doc="target copy after every k optimizer steps "
                                                 "(= TorchRL HardUpdate's interval k - 1)")
    num_updates: int = option(R, range=(1, 1_000), doc="optimizer steps per collected batch")


@dataclass
class ExampleLoggerConfig:
    """``logger`` (examples): torchrl's logger and the logging periods."""

    backend: str | None = option(R, choices=("csv", "tensorboard", "wandb"))
    exp_name: str = option(R)
    project_name: str | None = option(R, doc="W&B project")
    group_name: str | None = option(R, doc="W&B group")
    mode: str = option(R, choices=("online", "offline", "disabled"), doc="W&B mode")
    log_interval: int = steps_option(R, doc="frames between logs")
    test_interval: int = steps_option(R, doc="frames between greedy evaluations")
    num_test_episodes: int = option(R, range=(1, MAX_EVAL_SCENES))
    success_window: int = steps_option(R, doc="picks in the windowed training success")


@dataclass
class ExampleAgentsConfig:
    """``agents`` (csar_trainer): the simulated robots."""

    num_agents: int = option(R, range=(1, MAX_NUM_SIM), doc="simulated UR5s, one agent each")
    parallel_envs: bool = option(R)


@dataclass
class ExampleConfig:
    """``recipes/examples/{dqn_suction,csar_trainer}/config.yaml``, the keys of both."""

    seed: int = seed_option(R)
    num_threads: int = option(R, range=(1, MAX_THREADS), doc="torch threads")
    run_dir: str | None = option(R)
    progress: bool = option(R, doc="tqdm progress bar")
    device: str | None = option(R, kind="device", doc="null: torchrl's get_available_device()")
    env: SimEnvConfig = _section(SimEnvConfig, target="csar_torchrl.envs.SimUR5Env")
    net: NetConfig = _section(NetConfig, target="csar_torchrl.modules.SuctionNet")
    collector: CollectorConfig = _section(CollectorConfig)
    buffer: BufferConfig = _section(BufferConfig)
    optim: OptimConfig = _section(OptimConfig)
    loss: LossConfig = _section(LossConfig)
    logger: ExampleLoggerConfig = _section(ExampleLoggerConfig)
    agents: ExampleAgentsConfig = _section(ExampleAgentsConfig)
    consensus: ConsensusConfig = _section(ConsensusConfig)


# ---------------------------------------------------------------------------- other recipes
#: object sets the one-agent sim pre-training recipe trains on
PRETRAIN_SIM_OBJECT_SETS = ("cubes", "cylinders", "novel", "unseen")
#: greedy picks per object set and seed (novel_objects)
MAX_EVAL_PICKS = 100_000
#: CartPole (consensus_cartpole): frames per agent, replay size and batch
MAX_FRAMES = 100_000_000
MAX_CARTPOLE_BATCH = 65_536


@dataclass
class PretrainSimEnvConfig(SimEnvConfig):
    """``env`` (pretrain_sim): a SimUR5Env on one object set."""

    object_set: str = option(R, choices=PRETRAIN_SIM_OBJECT_SETS)


@dataclass
class TrainConfig:
    """``train`` (pretrain_sim): when the one-agent pre-training stops and checkpoints."""

    max_steps: int = steps_option(R)
    success_target: float = option(R, **_FRACTION)
    success_window: int = steps_option(R)
    checkpoint_every: int = steps_option(R)


@dataclass
class PretrainSimLoggerConfig:
    """``logger`` (pretrain_sim)."""

    backend: str = option(R, choices=("csv", "tensorboard"))


@dataclass
class PretrainSimConfig:
    """``recipes/config/pretrain_sim/config.yaml``: one sim agent pre-trained to a target."""

    seed: int = seed_option(R)
    device: str = option(R)
    num_threads: int = option(R, range=(1, MAX_THREADS))
    run_dir: str | None = option(R)
    resume: bool = option(R)
    overwrite: bool = option(R)
    resume_allow_changes: list[str] = option(R)
    env: PretrainSimEnvConfig = _section(PretrainSimEnvConfig,
                                         target="csar_torchrl.envs.SimUR5Env")
    net: NetConfig = _section(NetConfig, target="csar_torchrl.modules.SuctionNet")
    agent: AgentConfig = _section(AgentConfig, target="self")
    train: TrainConfig = _section(TrainConfig)
    logger: PretrainSimLoggerConfig = _section(PretrainSimLoggerConfig)


@dataclass
class NovelObjectsConfig:
    """``recipes/config/novel_objects/config.yaml``: greedy picks of trained runs per set."""

    seeds: list[int] = option(R, items={"range": (0, SEED_MAX),
                                        "doc": "numpy's 32-bit seed range"}, length=(1, None))
    csar_preset: str = option(R)
    csar_overrides: list[str] = option(R)
    out_dir: str = option(R)
    train_run: str | None = option(R)
    object_sets: list[str] = option(R, length=(1, None))
    object_set_key: str = option(R)
    eval_env: str = option(R, choices=("real", "sim", "auto"))
    num_picks: int = option(R, range=(1, MAX_EVAL_PICKS))
    num_threads: int = option(R, range=(1, MAX_THREADS))


def _frames(lo: int = 1) -> Any:
    return option(R, range=(lo, MAX_FRAMES))


def _same_as(schema: type, name: str) -> Any:
    """A field with the metadata of ``schema``'s field ``name`` (one rule for both)."""
    (f,) = [f for f in fields(schema) if f.name == name]
    return field(default=R, metadata=f.metadata)


@dataclass
class CartpoleCollectorConfig:
    """``collector`` (consensus_cartpole), frames per agent."""

    frames_per_batch: int = _frames()
    total_frames: int = _frames()
    init_random_frames: int = _frames(0)
    eps_start: float = option(R, range=(0, 1))
    eps_end: float = option(R, range=(0, 1))
    annealing_frames: int = _frames()


@dataclass
class CartpoleLossConfig:
    """``loss`` (consensus_cartpole): TorchRL's DQN loss and its hard update."""

    gamma: float = option(R, range=(0, 1))
    hard_update_freq: int = _frames()
    num_updates: int = option(R, range=(1, 1_000))


@dataclass
class CartpoleConsensusConfig:
    """``consensus`` (consensus_cartpole): the CSAR recipe's order, period and rounds."""

    enabled: bool = option(R)
    topology: str = option(R, choices=("complete", "ring", "star", "line"))
    order: str = _same_as(ConsensusConfig, "order")
    every: int = _same_as(ConsensusConfig, "every")
    steps: int = _same_as(ConsensusConfig, "steps")


@dataclass
class CartpoleConfig:
    """``recipes/config/consensus_cartpole/config.yaml``: M TorchRL DQN agents on CartPole."""

    @dataclass
    class Env:
        env_name: str = option(R)

    @dataclass
    class Agents:
        num_agents: int = option(R, range=(1, MAX_NUM_SIM))

    @dataclass
    class Model:
        num_cells: list[int] = option(R, items={"range": (1, 4096)})

    @dataclass
    class Buffer:
        buffer_size: int = _frames()
        batch_size: int = option(R, range=(1, MAX_CARTPOLE_BATCH))

    @dataclass
    class Optim:
        lr: float = option(R, range=(0, None), lo_open=True)

    @dataclass
    class Logger:
        log_interval: int = _frames()

    @dataclass
    class Eval:
        num_episodes: int = option(R, range=(1, 10_000))

    seed: int = seed_option(R)
    env: Env = _section(Env)
    agents: Agents = _section(Agents)
    model: Model = _section(Model)
    collector: CartpoleCollectorConfig = _section(CartpoleCollectorConfig)
    buffer: Buffer = _section(Buffer)
    optim: Optim = _section(Optim)
    loss: CartpoleLossConfig = _section(CartpoleLossConfig)
    consensus: CartpoleConsensusConfig = _section(CartpoleConsensusConfig)
    logger: Logger = _section(Logger)
    eval: Eval = _section(Eval)

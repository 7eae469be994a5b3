"""Training (the library): the pixel DQN agent, checkpoints, the CSAR loop, the runner, strategies,
metrics and frozen evaluation.

Nothing here reads run folders or recipe configs; that is the application,
:mod:`csar_torchrl.experiments`, which builds on this package (never the other way round).
"""

from csar_torchrl.training.agent import PixelDQNAgent
from csar_torchrl.training.agent_config import AgentConfig
from csar_torchrl.training.checkpoint import (
    CheckpointError,
    capture_rng_state,
    content_sha256,
    file_digests,
    load_agent_checkpoint,
    load_checkpoint,
    restore_rng_state,
    save_agent_checkpoint,
    save_checkpoint,
    verify_file_digests,
)
from csar_torchrl.training.csar import CSARLoop, derive_seed
from csar_torchrl.training.metrics import SuccessTracker, steps_to_threshold, windowed_success
from csar_torchrl.training.pretrained import load_pretrained
from csar_torchrl.training.strategies import (
    REAL_ROBOT,
    STRATEGIES,
    RobotLayout,
    is_real,
    robot_layout,
)
from csar_torchrl.training.topology import make_topology

__all__ = [
    "PixelDQNAgent",
    "AgentConfig",
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "capture_rng_state",
    "restore_rng_state",
    "save_agent_checkpoint",
    "load_agent_checkpoint",
    "content_sha256",
    "file_digests",
    "verify_file_digests",
    "CSARLoop",
    "derive_seed",
    "SuccessTracker",
    "steps_to_threshold",
    "windowed_success",
    "REAL_ROBOT",
    "STRATEGIES",
    "RobotLayout",
    "is_real",
    "load_pretrained",
    "make_topology",
    "robot_layout",
]

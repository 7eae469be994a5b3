"""Greedy evaluation of a trained agent (e.g. the real agent on novel objects)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from csar_torchrl.training.checkpoint import load_checkpoint
from csar_torchrl.training.csar import derive_seed

__all__ = ["evaluate_greedy", "load_final_agent_state"]


@torch.no_grad()
def evaluate_greedy(agent: Any, env: Any, *, num_picks: int, seed: int = 0) -> list[bool]:
    """Suction outcomes of ``num_picks`` greedy picks (no exploration, no learning).

    The env is seeded with ``seed`` and reset whenever an episode ends (all objects picked or
    the env's step limit), so the picks span several scenes.
    """
    env.set_seed(derive_seed(seed, 0, 0))
    td = env.reset()
    out = []
    for _ in range(num_picks):
        td = agent.act(td, explore=False)
        step, td = env.step_and_maybe_reset(td)
        out.append(bool(step.get(("next", "suction_success")).reshape(-1)[0]))
    return out


def load_final_agent_state(run_dir: str | os.PathLike, robot: str = "real") -> dict[str, Any]:
    """The final state of the agent that drove ``robot`` in a finished run (``final.pt``)."""
    path = Path(run_dir) / "final.pt"
    state = load_checkpoint(path)
    if robot not in state["names"]:
        raise ValueError(f"run {run_dir} has robots {state['names']}, no {robot!r}; pass a run "
                         "of strategy sim_and_real / sim_to_real / shared_replay.")
    return state["agents"][state["agent_of_env"][state["names"].index(robot)]]

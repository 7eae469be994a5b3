"""Fault injection for the distributed tests: a runner op registered from the command line.

    callbacks=[{_target_:tests.recipes.faults.FaultInjection,kill_rank:1,at_step:8}]

The run instantiates it with its ``rank``, torchrun ``attempt`` and ``log``
(:func:`csar_torchrl.experiments.callbacks.instantiate_callbacks`); nothing of it is in the library.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from typing import Any


def fault_args(kill_rank: int, at_step: int, *, mode: str = "kill", on_attempt: int = 0) -> str:
    """The hydra override that registers a :class:`FaultInjection`."""
    return ("callbacks=[{_target_:tests.recipes.faults.FaultInjection,"
            f"kill_rank:{kill_rank},at_step:{at_step},mode:{mode},on_attempt:{on_attempt}}}]")


class FaultInjection:
    """``pre_step`` op: rank ``kill_rank`` SIGKILLs itself at the start of step ``at_step``.

    Only on torchrun attempt ``on_attempt``. ``mode="hang"``: it first stays alive but silent
    for ``hang_s`` (the others must time out), then SIGKILLs itself.
    """

    dest = "pre_step"

    def __init__(self, *, kill_rank: int, at_step: int, rank: int, attempt: int = 0,
                 on_attempt: int = 0, mode: str = "kill", hang_s: float = 3600.0,
                 log: logging.Logger | None = None) -> None:
        if mode not in ("kill", "hang"):
            raise ValueError(f"mode must be kill or hang, got {mode!r}")
        self.armed = int(kill_rank) == int(rank) and int(attempt) == int(on_attempt)
        self.at_step, self.mode, self.hang_s = int(at_step), mode, float(hang_s)
        self.log = log or logging.getLogger(__name__)

    def __call__(self, *, step: int, out: Any, runner: Any) -> None:
        if not self.armed or step != self.at_step:
            return
        self.log.warning("fault injection (mode=%s) at step %d", self.mode, step)
        for h in self.log.handlers:
            h.flush()
        sys.stdout.flush()
        sys.stderr.flush()
        if self.mode == "hang":
            time.sleep(self.hang_s)
        os.kill(os.getpid(), signal.SIGKILL)

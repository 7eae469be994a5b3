"""The rank's identity and the collectives module of a distributed run (no pickling)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from csar_torchrl.experiments.distributed_rank import RankCollectives, RankContext, rank_names
from csar_torchrl.experiments.distributed_run import DistributedCSARRun

REPO = Path(__file__).resolve().parents[2]


def test_rank_context_reads_torchrun_variables_and_names_what_is_missing():
    ctx = RankContext({"RANK": "2", "WORLD_SIZE": "3", "TORCHELASTIC_RESTART_COUNT": "1",
                       "TORCHELASTIC_RUN_ID": "x"})
    assert (ctx.rank, ctx.world_size, ctx.local_rank, ctx.attempt) == (2, 3, 2, 1)
    assert ctx.under_torchrun
    with pytest.raises(ValueError, match="WORLD_SIZE is not set"):
        RankContext({"RANK": "0"})


def test_rank_names_refuses_a_real_rank_outside_the_job():
    assert rank_names(2, 1) == ["sim0", "real"]
    with pytest.raises(ValueError, match="real_rank=2"):
        rank_names(2, 2)


def test_the_run_gets_its_collectives_from_rank_collectives():
    assert issubclass(DistributedCSARRun, RankCollectives)
    for name in ("_collective", "_agree_run_dir", "_agree_resume_step", "_regroup"):
        assert name not in DistributedCSARRun.__dict__ and name in RankCollectives.__dict__


@pytest.mark.parametrize("path", ["csar_torchrl/experiments/distributed_run.py",
                                  "csar_torchrl/experiments/distributed_rank.py"])
def test_no_pickling_collectives_or_private_torch_apis(path):
    tree = ast.parse((REPO / path).read_text())
    used = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    pickling = {"all_gather_object", "broadcast_object_list", "gather_object",
                "scatter_object_list", "send_object_list", "recv_object_list"}
    assert not used & pickling
    assert "_get_default_store" not in used and "distributed_c10d" not in used

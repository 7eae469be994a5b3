"""D9 at the collective boundary: 3 real gloo ranks on 127.0.0.1, one of them a bad peer.

What a peer sends is not trusted: an announced length is bounded before anything is allocated,
a message that is not UTF-8 JSON is a ``ConsensusPeerError`` naming the peer, a NaN in one rank's
agent refuses the mix on every rank (nothing written, the group still usable), and a peer that
skips its check has its chunk refused. Every case ends within seconds
(tests/consensus/_peer_workers.py runs them in one spawn, in step, and records the outcomes).
"""

import json
import time

import pytest
import torch.multiprocessing as mp

from tests._launch import free_port
from tests.consensus import _peer_workers as w

pytestmark = pytest.mark.xdist_group("distributed")  # real ranks: one such test at a time

HONEST = [0, 2]
FAST_S = 5.0  # each bad message is refused within seconds, not after a collective timeout


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("peers")
    ctx = mp.get_context("spawn")
    port = free_port()
    procs = [ctx.Process(target=w.worker, args=(r, port, str(out))) for r in range(w.WORLD)]
    for p in procs:
        p.start()
    end = time.monotonic() + 240  # spawned ranks import torch on a shared 2-core machine
    while time.monotonic() < end and any(p.is_alive() for p in procs):
        time.sleep(0.1)
    for p in procs:  # our own children only, by pid
        if p.is_alive():
            p.kill()
        p.join(5)
    res = [json.loads(f.read_text()) if (f := out / f"rank{r}.json").exists() else {}
           for r in range(w.WORLD)]
    for r, p in enumerate(procs):
        res[r]["exitcode"] = p.exitcode
    return res


def test_every_rank_ran_every_case_and_exited(results):
    assert [res["exitcode"] for res in results] == [0] * w.WORLD
    assert all(res.get("done") for res in results), results


def _peer_error(res: dict, case: str) -> str:
    got = res.get(case)
    assert got["type"] == "ConsensusPeerError", got
    assert got["elapsed"] < FAST_S, got
    return got["error"]


@pytest.mark.parametrize(("case", "words"), [
    ("huge_length", "announced 35184372088832 bytes for its all_gather_bytes message"),
    ("negative_length", "announced -5 bytes for its all_gather_bytes message"),
    ("broadcast_huge_length", "announced 35184372088832 bytes for its broadcast_bytes message"),
])
def test_an_announced_length_out_of_bounds_is_refused_before_allocating(results, case, words):
    for r in HONEST:
        err = _peer_error(results[r], case)
        assert f"rank {r}: rank 1 {words}" in err, err
        assert "max_bytes=16777216" in err and "refused before allocating them" in err


@pytest.mark.parametrize(("case", "cause"), [
    ("bad_utf8", "UnicodeDecodeError"),
    ("deep_json", "RecursionError"),
    ("not_json", "JSONDecodeError"),
    ("broadcast_not_json", "UnicodeDecodeError"),
])
def test_a_message_that_is_not_utf8_json_is_a_peer_error_naming_the_rank(results, case, cause):
    for r in HONEST:
        err = _peer_error(results[r], case)
        assert f"rank {r}: the message from rank 1 (" in err and "is not UTF-8 JSON" in err, err
        assert cause in err and "run the same code on every rank" in err


def test_a_nan_in_one_rank_refuses_the_mix_on_every_rank_and_changes_nothing(results):
    for r in range(w.WORLD):
        got = results[r]["nan_agent"]
        assert got["type"] == "NonFiniteAgentError", got
        assert got["elapsed"] < FAST_S, got
        assert "rank 2 ('real') holds NaN or inf in 'param:2.bias'" in got["error"], got
        assert "no parameter of any agent was written" in got["error"]
        assert got["untouched"] is True and got["num_mixes"] == 0, got  # bitwise, every rank
        after = results[r]["after_restore"]  # the group is still usable after the refusal
        assert after["type"] is None and after["finite"] and after["changed"], after


def test_a_peer_that_sends_nan_despite_its_flag_is_refused(results):
    for r in range(w.WORLD):  # rank 2 sees its own row too: every rank stops at that chunk
        err = _peer_error(results[r], "lying_peer")
        assert "rank(s) [2] sent NaN or inf parameters" in err, err
        assert results[r]["lying_peer"]["untouched"] is True  # the NaN was in the first chunk


def test_an_exchange_has_a_total_deadline(results):
    for r in (0, 1):
        got = results[r]["deadline"]
        assert got["type"] == "ConsensusPeerError", got
        assert got["elapsed"] < 3.0, got
        assert f"rank {r}: all_gather_bytes did not complete within timeout_s=1 s" in got[
            "error"], got

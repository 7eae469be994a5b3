"""The one outer loop (training/runner.py): op order, stopping, checkpoints at boundaries, and ops
registered from a config's ``callbacks`` list (how the distributed tests inject faults)."""

from __future__ import annotations

import pytest

from csar_torchrl.consensus import ConsensusMixer, Topology, TopologySchedule
from csar_torchrl.experiments import RunCheckpointer
from csar_torchrl.experiments.callbacks import instantiate_callbacks
from csar_torchrl.experiments.run_logger import RunLogger
from csar_torchrl.training import load_checkpoint
from csar_torchrl.training.csar import CSARLoop
from csar_torchrl.training.metrics import SuccessTracker
from csar_torchrl.training.runner import Runner
from tests.consensus.test_schedule import FakeAgent, FakeEnv


class _Loop:
    """A loop whose robot succeeds on even steps; records resets and steps."""

    def __init__(self):
        self.iteration, self.events = 0, []

    def step(self):
        self.iteration += 1
        self.events.append(("step", self.iteration))
        return {"sim0": {"success": float(self.iteration % 2 == 0), "reward": 1.0,
                         "loss": 0.5, "epsilon": 0.3}}

    def reset(self, seed, *, key, rebuild=False):
        self.events.append(("reset", key, rebuild))

    def state_dict(self):
        return {"iteration": self.iteration}

    def load_state_dict(self, state):
        self.iteration = state["iteration"]


class Recorder:
    """An op for ``callbacks=``; gets ``rank`` and ``log`` from the run when it asks for them."""

    def __init__(self, *, dest: str = "post_step", stop_at: int | None = None, rank: int = -1):
        self.dest, self.stop_at, self.rank, self.calls = dest, stop_at, rank, []

    def __call__(self, *, step, out, runner):
        self.calls.append((step, out is None, runner.tracker.steps("sim0")))
        if self.dest == "step_log":
            return {"extra/value": float(step)}
        return self.stop_at is not None and step >= self.stop_at


def _runner(tmp_path, loop, total=7, every=3, env_resync="rebuild"):
    return Runner(loop, agents=[], tracker=SuccessTracker(["sim0"], window=2),
                  logger=RunLogger(tmp_path, backend="csv"),
                  checkpointer=RunCheckpointer(tmp_path / "checkpoints", keep=5),
                  total_steps=total, every=every, env_resync=env_resync, seed=0,
                  extra_state=lambda: {"levels_reached": {"0.50": 2}})


def test_ops_run_in_order_and_checkpoints_follow_resets(tmp_path):
    loop = _Loop()
    runner = _runner(tmp_path, loop)
    pre, log, post = Recorder(dest="pre_step"), Recorder(dest="step_log"), Recorder()
    for op in (pre, log, post):
        runner.register_op(op.dest, op)
    result = runner.run()
    assert result.last_step == 7 and not result.stopped_early
    # pre_step before the iteration (tracker not yet updated), the others after it
    assert pre.calls[0] == (1, True, 0) and log.calls[0] == (1, False, 1) == post.calls[0][:3]
    # reset at 0 and at each boundary before its checkpoint; none after the last step
    assert [e for e in loop.events if e[0] == "reset"] == [
        ("reset", 0, False), ("reset", 3, True), ("reset", 6, True)]
    ck = RunCheckpointer(tmp_path / "checkpoints")
    assert ck.latest_step() == 6
    state = load_checkpoint(ck.latest() / "state.pt")
    assert state["loop"] == {"iteration": 6} and state["levels_reached"] == {"0.50": 2}
    assert state["tracker"]["history"]["sim0"] == [0, 1, 0, 1, 0, 1]
    rows = (tmp_path / "logs/csv/scalars/extra/value.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows] == [str(k) for k in range(1, 8)]


def test_a_post_step_op_stops_the_run_before_the_checkpoint(tmp_path):
    loop = _Loop()
    runner = _runner(tmp_path, loop, total=10, every=3)
    runner.register_op("post_step", Recorder(stop_at=3))
    result = runner.run()
    assert result.last_step == 3 and result.stopped_early
    assert RunCheckpointer(tmp_path / "checkpoints").latest_step() is None


def test_resume_restores_state_and_reset_uses_the_start_step(tmp_path):
    first = _runner(tmp_path / "a", _Loop())
    first.run()
    state = RunCheckpointer(tmp_path / "a" / "checkpoints").load([])
    loop = _Loop()
    again = _runner(tmp_path / "b", loop)
    rng = again.restore(state)
    again.run(6, rng_state=rng)
    assert loop.events[0] == ("reset", 6, False) and loop.events[1] == ("step", 7)
    assert again.tracker.history["sim0"] == first.tracker.history["sim0"]
    # one wall time a CSAR iteration, the first 6 from the checkpoint, the 7th measured again
    assert len(first.iteration_time_s) == len(again.iteration_time_s) == 7
    assert again.iteration_time_s[:6] == first.iteration_time_s[:6]
    assert min(again.iteration_time_s) >= 0.0


def test_callbacks_from_config(tmp_path):
    ops = instantiate_callbacks(
        [{"_target_": "tests.training.test_runner.Recorder", "dest": "pre_step"}],
        rank=2, log=None, attempt=0)
    (dest, op), = ops
    assert dest == "pre_step" and op.rank == 2  # run context passed where accepted
    with pytest.raises(ValueError, match="not a hydra node"):
        instantiate_callbacks(["tests.training.test_runner.Recorder"])
    with pytest.raises(ValueError, match="dest 'later' is not one of"):
        instantiate_callbacks([{"_target_": "tests.training.test_runner.Recorder",
                                "dest": "later"}])
    runner = _runner(tmp_path, _Loop())
    with pytest.raises(ValueError, match="unknown destination"):
        runner.register_op("after", op)
    with pytest.raises(ValueError, match="checkpoint.env_resync must be one of"):
        _runner(tmp_path, _Loop(), env_resync="sometimes")
    with pytest.raises(ValueError, match="env_resync must be one of .*'never'"):
        _runner(tmp_path, _Loop(), env_resync="none")  # the old name of "never"


class _MixLog(ConsensusMixer):
    """A real mixer recording ``(loop iteration, topology)`` at every mix."""

    def __init__(self, nets, loop_ref):
        # the topology changes with the mix count: a resume out of phase mixes on another graph
        super().__init__(nets, TopologySchedule([Topology.ring(3), Topology.line(3)]))
        self.loop_ref, self.log = loop_ref, []

    def mix(self, *args, **kwargs):
        graph = "ring" if self.topology_at() == Topology.ring(3) else "line"
        self.log.append((self.loop_ref[0].iteration, graph))
        super().mix(*args, **kwargs)


def _mixing_runner(tmp_path, total):
    ref = []
    agents = [FakeAgent(s) for s in range(3)]
    mixer = _MixLog([a.net for a in agents], ref)
    loop = CSARLoop(agents, envs=[FakeEnv() for _ in agents], names=["sim0", "sim1", "sim2"],
                    mixer=mixer, order="atc", mix_every=3)
    ref.append(loop)
    runner = Runner(loop, agents=[], tracker=SuccessTracker(loop.names, window=2),
                    logger=RunLogger(tmp_path, backend="csv"),
                    checkpointer=RunCheckpointer(tmp_path / "checkpoints", keep=5),
                    total_steps=total, every=4, env_resync="reseed", seed=0)
    return runner, mixer


def test_a_resumed_run_mixes_at_the_same_steps_on_the_same_graphs(tmp_path):
    """The mixing schedule has one owner (the loop's hook and its mixer's count), saved with
    the loop: a run resumed from its step-8 checkpoint mixes where the uninterrupted one does,
    on the topology the mix count selects, and ends with the same counts."""
    whole, whole_mixer = _mixing_runner(tmp_path / "a", 11)
    whole.run()
    assert [t for t, _ in whole_mixer.log] == [0, 3, 6, 9]  # iterations 0, k, 2k, ...
    state = RunCheckpointer(tmp_path / "a" / "checkpoints").load([])
    assert state["step"] == 8 and "mixer" not in state  # one path: inside the loop's state
    resumed, resumed_mixer = _mixing_runner(tmp_path / "b", 11)
    resumed.run(8, rng_state=resumed.restore(state))
    assert resumed_mixer.log == whole_mixer.log[3:] == [(9, "line")]
    assert resumed.loop.num_mixes == whole.loop.num_mixes == resumed_mixer.num_mixes == 4
    assert resumed.loop.consensus_hook.num_iterations == whole.loop.consensus_hook.num_iterations

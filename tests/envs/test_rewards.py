"""The paper's graded and binary rewards."""

import pytest

from csar_torchrl.envs.rewards import (
    BinaryReward,
    ClearanceReward,
    GradedReward,
    make_reward,
    reward_measure,
)


def test_graded_reward_bands():
    r = GradedReward()
    assert r(True, 0.0) == 2000.0
    assert r(True, 0.005) == 2000.0
    assert r(True, 0.0051) == 1000.0
    assert r(True, 0.010) == 1000.0
    assert r(True, 0.0149) == 100.0
    assert r(True, 0.016) == 1.0
    assert r(False, 0.0) == 0.0
    custom = GradedReward(thresholds=(0.01,), values=(5.0,), fallback=0.5)
    assert custom(True, 0.005) == 5.0 and custom(True, 0.02) == 0.5


def test_binary_and_errors():
    assert BinaryReward()(True, None) == 2000.0 and BinaryReward()(False, 0.0) == 0.0
    assert make_reward("binary")(True, None) == 2000.0
    with pytest.raises(ValueError, match="reward='binary'"):
        make_reward("graded")(True, None)
    with pytest.raises(ValueError, match="Unknown reward"):
        make_reward("dense")
    with pytest.raises(ValueError, match="one value per threshold"):
        GradedReward(thresholds=(0.1, 0.2), values=(1.0,))
    assert make_reward(lambda s, d: 7.0)(True, None) == 7.0


def test_clearance_reward_bands_and_measure():
    r = make_reward("clearance")
    assert isinstance(r, ClearanceReward) and reward_measure(r) == "clearance"
    assert r(True, 0.006) == 2000.0 and r(True, 0.0059) == 1000.0
    assert r(True, 0.003) == 1000.0 and r(True, 0.0029) == 100.0
    assert r(True, 0.001) == 100.0 and r(True, 0.0) == 1.0 and r(True, -0.002) == 1.0
    assert r(False, 0.01) == 0.0 and r(False, None) == 0.0
    with pytest.raises(ValueError, match="reward='binary'"):
        r(True, None)
    with pytest.raises(ValueError, match="must decrease"):
        ClearanceReward(thresholds=(0.001, 0.003), values=(1.0, 2.0))
    with pytest.raises(ValueError, match="one value per threshold"):
        ClearanceReward(thresholds=(0.003,), values=(1.0, 2.0))
    assert reward_measure(GradedReward()) == reward_measure(BinaryReward()) == "distance"

    def odd(success, x):
        return 1.0

    odd.measure = "height"
    with pytest.raises(ValueError, match="'distance' or 'clearance'"):
        reward_measure(odd)

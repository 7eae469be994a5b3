"""The paper's graded and binary rewards."""

import pytest

from csar_torchrl.envs.rewards import BinaryReward, GradedReward, make_reward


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

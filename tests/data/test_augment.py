import numpy as np
import pytest
import torch
from tensordict import TensorDict

from csar_torchrl.data import RandomD4


def _batch(b=64, h=5, w=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    depth = torch.rand(b, 1, h, w, generator=g)
    color = torch.randint(0, 256, (b, 3, h, w), generator=g, dtype=torch.uint8)
    mask = torch.rand(b, h * w, generator=g) > 0.3
    action = torch.randint(0, h * w, (b,), generator=g)
    nxt = TensorDict(depth_heightmap=depth + 1.0, color_heightmap=color.flip(1),
                     action_mask=mask.clone(), reward=torch.ones(b, 1), batch_size=[b])
    return TensorDict(depth_heightmap=depth, color_heightmap=color, action_mask=mask,
                      action=action, next=nxt, batch_size=[b])


def _numpy_symmetries(x):
    """The 8 symmetries of a square array, by numpy (independent of the code under test)."""
    out = []
    for m in (x, np.fliplr(x)):
        out += [np.rot90(m, k) for k in range(4)]
    return out


def test_action_follows_its_pixel_and_state_and_next_share_the_transform():
    td = _batch()
    out = RandomD4(5, 5, generator=torch.Generator().manual_seed(1))(td)
    seen = set()
    for i in range(td.shape[0]):
        d0, d1 = td["depth_heightmap"][i, 0].numpy(), out["depth_heightmap"][i, 0].numpy()
        matches = [k for k, s in enumerate(_numpy_symmetries(d0)) if np.array_equal(s, d1)]
        assert len(matches) == 1, "the output is not one of the 8 symmetries of the input"
        k = matches[0]
        seen.add(k)
        sym = _numpy_symmetries
        assert np.array_equal(sym(td["next", "depth_heightmap"][i, 0].numpy())[k],
                              out["next", "depth_heightmap"][i, 0].numpy())
        for c in range(3):
            assert np.array_equal(sym(td["color_heightmap"][i, c].numpy())[k],
                                  out["color_heightmap"][i, c].numpy())
        assert np.array_equal(sym(td["action_mask"][i].view(5, 5).numpy())[k],
                              out["action_mask"][i].view(5, 5).numpy())
        # the executed pixel: its value moves with it
        a0, a1 = int(td["action"][i]), int(out["action"][i])
        assert d0.flat[a0] == d1.flat[a1]
        marker = np.zeros((5, 5))
        marker.flat[a0] = 1
        assert sym(marker)[k].flat[a1] == 1
    assert len(seen) == 8, f"64 draws should hit all 8 symmetries, got {sorted(seen)}"
    # untouched keys and the input itself
    assert torch.equal(out["next", "reward"], td["next", "reward"])
    assert torch.equal(td["depth_heightmap"], _batch()["depth_heightmap"])


def test_non_square_maps_keep_their_shape():
    td = _batch(b=16, h=4, w=6)
    td = td.exclude("action_mask", ("next", "action_mask"))
    out = RandomD4(4, 6, generator=torch.Generator().manual_seed(0))(td)
    assert out["depth_heightmap"].shape == td["depth_heightmap"].shape
    for i in range(16):
        a0, a1 = int(td["action"][i]), int(out["action"][i])
        assert td["depth_heightmap"][i].flatten()[a0] == out["depth_heightmap"][i].flatten()[a1]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="batch of transitions"):
        RandomD4(5, 5)(_batch()[0])
    with pytest.raises(ValueError, match="built for 4x4"):
        RandomD4(4, 4)(_batch())


def test_agent_trains_on_augmented_batches():
    from torchrl.data import Categorical

    from csar_torchrl.modules import SuctionNet
    from csar_torchrl.training import AgentConfig, PixelDQNAgent

    torch.manual_seed(0)
    agent = PixelDQNAgent(SuctionNet("lite", heightmap_size=16), action_spec=Categorical(256),
                          config=AgentConfig(batch_size=4, augment=True, precision="fp32"))
    obs = dict(color_heightmap=torch.zeros(3, 16, 16, dtype=torch.uint8),
               depth_heightmap=torch.rand(1, 16, 16))
    for _ in range(6):
        td = agent.act(TensorDict(obs))
        done = torch.ones(1, dtype=torch.bool)
        td["next"] = TensorDict(**obs, reward=torch.ones(1), done=done, terminated=done)
        agent.add(td)
        out = agent.train_step()
    assert np.isfinite(out["loss"])
    assert agent.config.augment is True
    with pytest.raises(ValueError, match="square heightmap"):
        PixelDQNAgent(SuctionNet("lite", heightmap_size=16), action_spec=Categorical(250),
                      config=AgentConfig(augment=True))


def test_reward_map_moves_with_the_heightmap_and_keeps_the_executed_picks_reward():
    td = _batch()
    td["reward_map"] = td["depth_heightmap"][:, 0] * 7.0  # a map we can find again
    out = RandomD4(5, 5, generator=torch.Generator().manual_seed(2))(td)
    for i in range(td.shape[0]):
        d0, d1 = td["depth_heightmap"][i, 0].numpy(), out["depth_heightmap"][i, 0].numpy()
        k = next(k for k, s in enumerate(_numpy_symmetries(d0)) if np.array_equal(s, d1))
        assert np.array_equal(_numpy_symmetries(td["reward_map"][i].numpy())[k],
                              out["reward_map"][i].numpy())
        a0, a1 = int(td["action"][i]), int(out["action"][i])
        assert td["reward_map"][i].flatten()[a0] == out["reward_map"][i].flatten()[a1]

"""ConsensusHook on a TorchRL Trainer (ATC: "post_optim" op; CTA: optimizer pre-step hook)."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs.libs.gym import GymEnv
from torchrl.modules import MLP, QValueActor
from torchrl.objectives import DQNLoss
from torchrl.trainers import Trainer

from csar_torchrl.consensus import ConsensusHook, ConsensusMixer, Topology


class MultiAgentDQNLoss(nn.Module):
    """M DQN losses on the same batch; the Trainer sums every "loss_*" entry."""

    def __init__(self, losses):
        super().__init__()
        self.losses = nn.ModuleList(losses)

    def forward(self, td):
        out = {f"loss_agent{k}": loss(td)["loss"] for k, loss in enumerate(self.losses)}
        return TensorDict(out, batch_size=[])


@pytest.mark.parametrize("order", ["atc", "cta"])
def test_trainer_registration(order):
    torch.manual_seed(0)
    env = GymEnv("CartPole-v1")
    actors = [
        QValueActor(MLP(in_features=4, out_features=2, num_cells=[16]), in_keys=["observation"],
                    spec=env.action_spec)
        for _ in range(2)
    ]
    loss = MultiAgentDQNLoss([DQNLoss(a, delay_value=False) for a in actors])
    optimizer = torch.optim.SGD(loss.parameters(), lr=1e-2)
    collector = Collector(env, actors[0], frames_per_batch=8, total_frames=32)
    trainer = Trainer(
        collector=collector, total_frames=32, frame_skip=1, optim_steps_per_batch=1,
        loss_module=loss, optimizer=optimizer, progress_bar=False, clip_grad_norm=False,
        log_interval=10**9, save_trainer_interval=10**9,
    )
    mixer = ConsensusMixer(actors, Topology.complete(2))
    hook = ConsensusHook(mixer, order=order)
    hook.register(trainer)
    d0 = mixer.disagreement()
    trainer.train()
    collector.shutdown()
    assert hook.num_mixes == 4 == mixer.num_mixes  # 32 frames / 8 per batch, 1 step per batch
    mixer.verify()
    if order == "atc":  # the last thing that happened is a complete-graph mix
        for p0, p1 in zip(actors[0].parameters(), actors[1].parameters(), strict=True):
            torch.testing.assert_close(p0, p1)
    else:
        assert mixer.disagreement() < 0.2 * d0

import pytest

from csar_torchrl.envs import SimUR5Env

from .sim_configs import SMALL


@pytest.fixture
def small_env():
    env = SimUR5Env(**SMALL)
    yield env
    if not env.is_closed:
        env.close()

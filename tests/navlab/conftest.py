import jax
import pytest

from navlab import make_env
from navlab.sim.config import default_config


@pytest.fixture(scope="session")
def env():
    return make_env(default_config().replace(max_trees=80))


@pytest.fixture(scope="session")
def jit_reset(env):
    return jax.jit(jax.vmap(env.reset))

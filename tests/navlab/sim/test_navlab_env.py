import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab import body_names, make_body, make_env
from navlab.sim.config import default_config, max_trees_for, validate_density
from navlab.sim.env import COLLISION, INVALID_ACTION, RUNNING
from navlab.sim.errors import DensityError, UnknownBodyError

pytestmark = pytest.mark.slow  # each test compiles its own programs: minutes in all on 2 cores


def test_same_key_same_episode(env, jit_reset):
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    a, b = jit_reset(keys), jit_reset(keys)
    assert np.array_equal(np.asarray(a.episode.forest.trees), np.asarray(b.episode.forest.trees))
    assert np.array_equal(np.asarray(a.obs), np.asarray(b.obs))
    c = jit_reset(jax.random.split(jax.random.PRNGKey(8), 4))
    assert not np.array_equal(np.asarray(a.episode.forest.trees), np.asarray(c.episode.forest.trees))


def test_observation_layout_and_ranges(env, jit_reset):
    s = jit_reset(jax.random.split(jax.random.PRNGKey(0), 8))
    assert s.obs.shape == (8, 75) and s.obs.dtype == jnp.float32
    o = np.asarray(s.obs)
    assert np.all((o[:, 0] >= 0) & (o[:, 0] <= 1)) and np.all(np.abs(o[:, 1]) <= 1)
    assert np.all((o[:, 2:66] >= 0) & (o[:, 2:66] <= 1))
    assert np.all(o[:, 66:] == 0)  # no commands yet
    step = jax.jit(jax.vmap(env.step))
    s2 = step(s, jnp.tile(jnp.array([5.0, -2.0, 0.3]), (8, 1)))  # clipped to (1.5, -0.6, 0.3)
    np.testing.assert_allclose(np.asarray(s2.obs)[:, 66:69], np.tile([1.5, -0.6, 0.3], (8, 1)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s2.obs)[:, 69:], 0.0)
    # goal distance normalisation: d / (30 sqrt 2)
    d = np.linalg.norm(np.asarray(s.episode.goal - s.episode.start), axis=1)
    np.testing.assert_allclose(o[:, 0], d / (30 * np.sqrt(2)), rtol=1e-5)
    assert np.all(d >= 10.0)


def test_nan_action_ends_episode_as_invalid(env, jit_reset):
    s = jit_reset(jax.random.split(jax.random.PRNGKey(1), 2))
    s2 = jax.vmap(env.step)(s, jnp.array([[jnp.nan, 0.0, 0.0], [0.5, 0.0, 0.0]]))
    assert int(s2.outcome[0]) == INVALID_ACTION and bool(s2.done[0])
    assert int(s2.outcome[1]) == RUNNING


def test_collision_with_wall_terminates_and_frozen_step(env):
    s = env.reset(jax.random.PRNGKey(3))
    from navlab.sim.bodies import KinematicState
    s = s.replace(body=KinematicState(pos=jnp.array([0.32, 15.0]), yaw=jnp.float32(np.pi), vel=jnp.array([1.0, 0, 0])))
    s = env.step(s, jnp.array([1.0, 0.0, 0.0]))
    assert int(s.outcome) == COLLISION and bool(s.done)
    assert float(s.reward) == pytest.approx(-10.0 + 50.0 * float(s.metrics["reward/progress"]) - 1.0, abs=1e-3)
    s2 = env.step_frozen(s, jnp.array([1.0, 0.0, 0.0]))
    assert int(s2.t) == int(s.t) and np.array_equal(np.asarray(s2.body.pos), np.asarray(s.body.pos))


def test_kinematic_lag_and_acceleration_limit():
    body = make_body("kinematic")
    b = body.reset(None, jnp.array([5.0, 5.0, 0.0]))
    b = body.step(b, jnp.array([1.5, 0.0, 0.0]))
    # accel limit 4 m/s^2 * 0.02 s = 0.08 m/s (the lag alone would give 0.3 m/s)
    assert float(b.vel[0]) == pytest.approx(0.08, abs=1e-6)
    for _ in range(200):
        b = body.step(b, jnp.array([1.0, 0.0, 0.5]))
    np.testing.assert_allclose(np.asarray(b.vel), [1.0, 0.0, 0.5], atol=1e-4)


def test_registry_and_density_errors():
    assert body_names() == ["go1", "kinematic"]
    with pytest.raises(UnknownBodyError, match="valid bodies: go1, kinematic"):
        make_body("go2")
    for bad in (0.0, -0.1, 0.51, float("nan"), "dense"):
        with pytest.raises(DensityError):
            validate_density(bad)
    with pytest.raises(DensityError, match="0.7"):
        make_env(default_config().replace(density=0.7))
    assert max_trees_for(0.16) >= 144 + 6 * 12


def test_density_is_traced_one_program():
    env = make_env(default_config().replace(max_trees=224))
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), 16)
    n1 = np.asarray(reset(keys, 0.01).episode.forest.n).mean()
    n2 = np.asarray(reset(keys, 0.16).episode.forest.n).mean()
    assert reset._cache_size() == 1
    assert 3 < n1 < 20 and 120 < n2 < 170


def test_step_autoreset_restarts_in_place_and_keeps_the_outcome(env):
    from navlab.sim.bodies import KinematicState
    s = env.reset(jax.random.PRNGKey(3))
    s = s.replace(body=KinematicState(pos=jnp.array([0.32, 15.0]), yaw=jnp.float32(np.pi), vel=jnp.array([1.0, 0, 0])))
    s = env.step(s, jnp.array([0.5, 0.0, 0.0]))  # one running step first: t = 1 (still clear of the wall)
    assert int(s.outcome) == RUNNING
    k = jax.random.PRNGKey(11)
    n = jax.jit(env.step_autoreset)(s, jnp.array([1.0, 0.0, 0.0]), k)
    fresh = env.reset(k)
    assert bool(n.done) and int(n.outcome) == COLLISION and float(n.metrics["reward/collision"]) == 1.0
    assert int(n.info["final_outcome"]) == COLLISION and int(n.info["final_t"]) == 2
    assert int(n.t) == 0 and float(n.path_length) == 0.0
    np.testing.assert_allclose(np.asarray(n.obs), np.asarray(fresh.obs), atol=1e-6)  # jit vs eager ulps
    np.testing.assert_array_equal(np.asarray(n.episode.forest.trees), np.asarray(fresh.episode.forest.trees))
    # a running env is just ``step``; the next step from the reset state is a normal step of the new episode
    s2 = env.reset(jax.random.PRNGKey(4))
    a = jnp.array([0.5, 0.1, 0.2])
    m = env.step_autoreset(s2, a, k)
    np.testing.assert_allclose(np.asarray(m.obs), np.asarray(env.step(s2, a).obs), atol=1e-6)
    assert int(m.info["final_t"]) == 0 and not bool(m.done)
    m2 = env.step_autoreset(n, a, k)
    assert int(m2.t) == 1 and not bool(m2.done)

"""navlab.sim.filters: the collision-cone filter never speeds the robot up toward an obstacle."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim import filters
from navlab.sim.nets import CMD_HIGH, CMD_LOW
from navlab.sim.errors import ConfigError

CFG = filters.CollisionConeConfig()
FILTER = jax.jit(filters.collision_cone_filter, static_argnums=2)


def _random_case(seed, n=4096):
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(seed), 4)
    obs = jax.random.uniform(k1, (n, 75))
    # half the scans get a close obstacle cluster somewhere
    close = jax.random.uniform(k2, (n, 64)) < 0.1
    obs = obs.at[:, 2:66].set(jnp.where(close, obs[:, 2:66] * 0.1, obs[:, 2:66]))
    cmd = jax.random.uniform(k3, (n, 3), minval=jnp.asarray(CMD_LOW), maxval=jnp.asarray(CMD_HIGH))
    return obs, cmd


@pytest.mark.parametrize("seed", range(5))
def test_never_increases_speed_toward_obstacles_in_cone(seed):
    obs, cmd = _random_case(seed)
    out = np.asarray(FILTER(obs, cmd, CFG))
    cmd, obs = np.asarray(cmd), np.asarray(obs)
    angles = np.asarray(filters.beam_angles())
    heading = np.arctan2(cmd[:, 1], cmd[:, 0])
    diff = np.abs(np.arctan2(np.sin(angles[None] - heading[:, None]), np.cos(angles[None] - heading[:, None])))
    in_cone = diff <= CFG.half_angle
    dirs = np.stack([np.cos(angles), np.sin(angles)], -1)  # [64, 2]
    toward_in = np.maximum(cmd[:, :2] @ dirs.T, 0.0)
    toward_out = np.maximum(out[:, :2] @ dirs.T, 0.0)
    # no beam direction in the cone (or anywhere) gets a larger approach speed
    assert np.all(toward_out[in_cone] <= toward_in[in_cone] + 1e-6)
    assert np.all(toward_out <= toward_in + 1e-6)
    speed_in, speed_out = np.linalg.norm(cmd[:, :2], axis=1), np.linalg.norm(out[:, :2], axis=1)
    assert np.all(speed_out <= speed_in + 1e-6)
    # the robot can stop before the nearest obstacle in the cone under the deceleration cap
    free = np.min(np.where(in_cone, obs[:, 2:66] * 10.0, 10.0), axis=1) - CFG.robot_radius - CFG.margin
    v_max = np.asarray(filters.stopping_speed(jnp.asarray(free), CFG))
    assert np.all(speed_out <= np.maximum(v_max, 0.0) + 1e-5)
    # yaw rate untouched, output inside the command box, direction kept
    np.testing.assert_array_equal(out[:, 2], cmd[:, 2])
    assert np.all(out >= CMD_LOW - 1e-6) and np.all(out <= CMD_HIGH + 1e-6)
    moving = speed_out > 1e-4
    cross = cmd[moving, 0] * out[moving, 1] - cmd[moving, 1] * out[moving, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-5)


def test_hand_case_wall_ahead():
    # beam 0 (forward) at 1.4 m: free = 1.4 − 0.3 − 0.1 = 1.0 m; a = 1, t_r = 0.02:
    # v_max = −0.02 + sqrt(0.0004 + 2) = 1.39441…; a 1.5 m/s forward command is cut to that
    obs = jnp.ones((1, 75)).at[0, 2].set(0.14)
    out = filters.collision_cone_filter(obs, jnp.array([[1.5, 0.0, 0.3]]), CFG)
    assert float(out[0, 0]) == pytest.approx(-0.02 + math.sqrt(0.0004 + 2.0), rel=1e-5)
    assert float(out[0, 2]) == pytest.approx(0.3)
    # obstacle behind (beam 32) does not slow a forward command
    obs_b = jnp.ones((1, 75)).at[0, 2 + 32].set(0.01)
    np.testing.assert_allclose(np.asarray(filters.collision_cone_filter(obs_b, jnp.array([[1.5, 0.0, 0.0]]), CFG)),
                               [[1.5, 0.0, 0.0]], rtol=1e-6)


def test_reads_only_lidar_and_command():
    obs, cmd = _random_case(9, n=64)
    changed = obs.at[:, :2].set(0.123).at[:, 66:].set(-7.0)
    np.testing.assert_array_equal(np.asarray(FILTER(obs, cmd, CFG)), np.asarray(FILTER(changed, cmd, CFG)))


def test_wraps_policy_fn_and_registry():
    f = filters.load_filter("collision-cone")
    assert f.name == "collision-cone" and f.config == filters.CollisionConeConfig()
    policy = f.wrap(lambda params, obs: jnp.tile(params, (obs.shape[0], 1)))
    obs = jnp.ones((2, 75)).at[:, 2].set(0.0)  # touching obstacle ahead
    out = jax.jit(policy)(jnp.array([1.0, 0.0, 0.5]), obs)
    np.testing.assert_allclose(np.asarray(out), [[0.0, 0.0, 0.5]] * 2, atol=1e-6)
    with pytest.raises(ConfigError, match="registered filters: collision-cone"):
        filters.load_filter("magic")
    with pytest.raises(ConfigError, match="registered filters: collision-cone"):
        filters.load_filter("collision_cone")  # one name: the hyphenated one, as in the component registry
    with pytest.raises(ConfigError, match="max_decel"):
        filters.make_collision_cone_filter(filters.CollisionConeConfig(max_decel=0.0))


def test_params_are_the_configs_fields():
    """A workspace's params dict is the config's fields over the defaults; anything else is refused."""
    f = filters.load_filter("collision-cone", {"half_angle": 0.2, "max_decel": 3})
    assert f.config == filters.CollisionConeConfig(half_angle=0.2, max_decel=3.0)
    assert filters.FILTERS["collision-cone"][1] == filters.CollisionConeConfig()
    with pytest.raises(ConfigError, match="no parameter 'cone_deg'; its parameters are half_angle: .*rad, in"):
        filters.load_filter("collision-cone", {"cone_deg": 30.0})
    with pytest.raises(ConfigError, match=r"half_angle 0.0 must be in \(0, 3.14159\]"):
        filters.load_filter("collision-cone", {"half_angle": 0.0})
    with pytest.raises(ConfigError, match="must be a finite number"):
        filters.load_filter("collision-cone", {"margin": float("nan")})


def test_filter_configs_import_no_jax():
    """The lab's server process checks filter params with this module, so it must not pull in JAX."""
    import subprocess
    import sys

    code = "import sys, navlab.sim.filter_configs; print(sorted(m for m in ('jax', 'jaxlib') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr


@pytest.mark.slow
def test_one_observation_as_the_evaluation_passes_it():
    """The evaluation calls a policy on one observation [75] (vmapped); the filter gives each row's answer."""
    obs, cmd = _random_case(3, n=4)
    batch = np.asarray(FILTER(obs, cmd, CFG))
    one = np.stack([np.asarray(FILTER(obs[i], cmd[i], CFG)) for i in range(4)])
    vmapped = np.asarray(jax.vmap(lambda o, c: filters.collision_cone_filter(o, c, CFG))(obs, cmd))
    np.testing.assert_allclose(one, batch, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(vmapped, batch, rtol=1e-6, atol=1e-7)

"""PPO's environment-free core: reward terms, config checks, and learning on a contextual bandit.

With done = 1 every step the rollout is a contextual bandit, so an online PPO loop runs without
the environment: obs random, reward −‖clip(a) − u(a*(obs))‖² in the unit command box.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.nets import NetworkSpec, command_to_unit
from navlab.train import ppo
from navlab.train.errors import ConfigError


def test_reward_terms_hand_case():
    # reached, d 2 -> 1.9: goal 250, progress 50·0.1 = 5, collision −10, fall 0,
    # smoothness −1·(0.1² + 0.2²) = −0.05; optional terms off (0)
    t = ppo.reward_terms(reached=jnp.array([1.0]), goal_dist=jnp.array([2.0]), next_goal_dist=jnp.array([1.9]),
                         collided=jnp.array([1.0]), fell=jnp.array([0.0]), command=jnp.array([[1.0, 0.2, 0.0]]),
                         prev_command=jnp.array([[0.9, 0.0, 0.0]]))
    expect = {"goal": 250.0, "progress": 5.0, "collision": -10.0, "fall": 0.0, "smoothness": -0.05,
              "backward": 0.0, "time_to_collision": 0.0, "stuck": 0.0, "waypoint_progress": 0.0}
    for k, v in expect.items():
        assert float(t[k][0]) == pytest.approx(v, abs=1e-5), k


def test_defaults_and_bad_config():
    c = ppo.default_config()
    assert (c.policy.hidden, c.learning_rate, c.clip_eps, c.entropy_coef, c.discount, c.gae_lambda, c.num_envs,
            c.unroll_length, c.update_epochs) == ((512, 256, 128), 3e-4, 0.15, 0.003, 0.997, 0.97, 512, 25, 8)
    with pytest.raises(ConfigError, match="num_minibatches 7"):
        ppo.make_learner(dataclasses.replace(c, num_minibatches=7))
    with pytest.raises(ConfigError, match="learning_rate -1"):
        ppo.make_learner(dataclasses.replace(c, learning_rate=-1.0))


def _expert_unit(obs):
    cmd = jnp.stack([1.5 * obs[..., 2], 0.6 * jnp.sin(jnp.pi * obs[..., 1]), 1.2 * obs[..., 1]], -1)
    return command_to_unit(cmd)


def test_ppo_learns_contextual_bandit_and_privileged_critic_shapes():
    s = dict(hidden=(32, 32))
    cfg = dataclasses.replace(ppo.default_config(), policy=NetworkSpec(head="gaussian", **s),
                              value=NetworkSpec(head="scalar", **s), critic_extra_dim=20, learning_rate=3e-3,
                              num_envs=64, unroll_length=4, update_epochs=4, num_minibatches=4,
                              entropy_coef=0.0, grad_clip=1.0)
    learner = ppo.make_learner(cfg)
    T, B = cfg.unroll_length, cfg.num_envs

    def rollout(state, key):
        k_obs, k_act = jax.random.split(key)
        obs = jax.random.uniform(k_obs, (T, B, 75)).at[..., 1].multiply(2.0).at[..., 1].add(-1.0)
        critic_obs = jnp.concatenate([obs, jnp.zeros((T, B, 20))], -1)
        _, a, logp, v = jax.vmap(learner.act, in_axes=(None, 0, 0, 0))(state.params, obs, critic_obs,
                                                                       jax.random.split(k_act, T))
        reward = -jnp.sum(jnp.square(jnp.clip(a, -1, 1) - _expert_unit(obs)), -1)
        return ppo.Rollout(obs, critic_obs, a, logp, v, reward, jnp.ones((T, B)))

    @jax.jit
    def iterate(state, key):
        def body(s, k):
            k1, k2 = jax.random.split(k)
            r = rollout(s, k1)
            s, m = learner.update(s, r, jnp.zeros(B), k2)
            return s, jnp.mean(r.reward)

        return jax.lax.scan(body, state, jax.random.split(key, 80))

    state = learner.init(jax.random.PRNGKey(0))
    state, rewards = iterate(state, jax.random.PRNGKey(1))
    rewards = np.asarray(rewards)
    assert np.all(np.isfinite(rewards))
    assert rewards[-10:].mean() > rewards[:10].mean() + 0.5  # mean reward clearly up
    test = jax.random.uniform(jax.random.PRNGKey(9), (500, 75)).at[:, 1].multiply(2.0).at[:, 1].add(-1.0)
    err = float(jnp.mean(jnp.sum(jnp.square(command_to_unit(learner.policy_fn(state.params, test))
                                            - _expert_unit(test)), -1)))
    assert err < 0.5 * (-rewards[:10].mean())
    assert int(state.step) == 80 * 4 * 4


def test_dagger_pieces():
    from navlab.train import dagger
    from navlab.train.errors import DatasetError

    cfg = dagger.DAggerConfig(beta0=1.0, beta_decay=0.5)
    assert [dagger.beta_for_round(cfg, r) for r in range(3)] == [1.0, 0.5, 0.25]
    s, e = jnp.zeros((1000, 3)), jnp.ones((1000, 3))
    mixed = np.asarray(dagger.mix_commands(jax.random.PRNGKey(0), 0.25, s, e))
    assert set(np.unique(mixed)) <= {0.0, 1.0} and 0.2 < mixed[:, 0].mean() < 0.3
    assert np.all(mixed == mixed[:, :1])  # a row is all expert or all student
    a = {"obs": np.zeros((2, 75)), "action": np.zeros((2, 3))}
    b = {"obs": np.ones((3, 75)), "action": np.ones((3, 3))}
    assert dagger.aggregate(a, b)["obs"].shape == (5, 75)
    with pytest.raises(DatasetError, match="keys"):
        dagger.aggregate(a, {"obs": np.zeros((1, 75))})
    with pytest.raises(ConfigError, match="beta0"):
        dagger.DAggerConfig(beta0=2.0).validate()

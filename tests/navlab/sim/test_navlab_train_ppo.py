"""PPO's environment-free core: reward terms, config checks, and learning on a contextual bandit.

With done = 1 every step the rollout is a contextual bandit, so an online PPO loop runs without
the environment: obs random, reward −‖clip(a) − u(a*(obs))‖² in the unit command box.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim.nets import NetworkSpec, command_to_unit
from navlab.sim.train import ppo
from navlab.sim.errors import ConfigError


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


@pytest.mark.slow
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
    from navlab.sim.train import dagger
    from navlab.sim.errors import DatasetError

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


# --------------------------------------------------------------------------- on the environment

SMALL = dict(policy=NetworkSpec(hidden=(64, 64), head="gaussian"), value=NetworkSpec(hidden=(64, 64), head="scalar"))
EVAL_EPISODES = 10  # per density, all six densities


def random_policy(params, obs):
    """Uniform random command in the box, keyed by the observation's bits (obs carries the history)."""
    del params
    seed = jax.lax.bitcast_convert_type(jnp.sum(obs * jnp.arange(1.0, 76.0)), jnp.uint32)
    u = jax.random.uniform(jax.random.PRNGKey(seed), (3,), minval=-1.0, maxval=1.0)
    from navlab.sim.nets import unit_to_command
    return unit_to_command(u)


@pytest.fixture(scope="module")
def random_baseline():
    from navlab.sim.evaluation import evaluate

    return evaluate(random_policy, {}, episodes=EVAL_EPISODES)


@pytest.mark.slow
def test_reward_terms_sum_as_configured():
    from navlab import make_env
    from navlab.sim.config import default_config as env_default

    env = make_env(env_default().replace(max_trees=80))
    B = 32
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), B))
    cmd = jax.random.uniform(jax.random.PRNGKey(4), (B, 3), minval=-1.0, maxval=1.0)
    from navlab.sim.nets import unit_to_command
    step = jax.jit(jax.vmap(env.step))
    for _ in range(20):  # a few steps so prev command, progress and smoothness are non-trivial
        s = step(s, unit_to_command(cmd))
    s = s.replace(done=jnp.zeros_like(s.done), outcome=jnp.zeros_like(s.outcome))
    nxt = step(s, unit_to_command(-cmd))
    # default scales: the five paper terms equal the environment's own reward (same RewardScales)
    cfg = ppo.default_config()
    terms = ppo.transition_reward_terms(env, s, nxt, None, cfg)
    paper = sum(terms[k] for k in ("goal", "progress", "collision", "fall", "smoothness"))
    np.testing.assert_allclose(np.asarray(paper), np.asarray(nxt.reward), rtol=1e-5, atol=1e-5)
    for k in ("backward", "time_to_collision", "stuck", "waypoint_progress"):
        assert float(jnp.max(jnp.abs(terms[k]))) == 0.0, k  # off by default
    # custom scales: every term is its scale times the unscaled quantity the env logs
    scales = ppo.PPORewardScales(goal=7.0, progress=3.0, collision=-2.0, fall=-5.0, smoothness=-0.5,
                                 time_to_collision=-1.0, stuck=-4.0)
    terms = ppo.transition_reward_terms(env, s, nxt, None, dataclasses.replace(cfg, rewards=scales))
    for k, scale in (("goal", 7.0), ("progress", 3.0), ("collision", -2.0), ("fall", -5.0), ("smoothness", -0.5)):
        np.testing.assert_allclose(np.asarray(terms[k]), scale * np.asarray(nxt.metrics[f"reward/{k}"]),
                                   rtol=1e-5, atol=1e-6, err_msg=k)
    ttc = ppo.time_to_collision(nxt.obs[:, 2:66] * 10.0, nxt.cmd_hist[:, 0], 0.3)
    np.testing.assert_allclose(np.asarray(terms["time_to_collision"]), -np.exp(-np.asarray(ttc)), rtol=1e-5)
    assert np.all(np.asarray(terms["stuck"]) <= 0) and np.all(np.isin(np.asarray(terms["stuck"]), [0.0, -4.0]))


def test_time_to_collision_hand_case():
    # one beam ahead at 2.3 m, robot radius 0.3, vx 1 m/s: (2.3 − 0.3) / 1 = 2 s; others far away
    lidar = jnp.full((64,), 10.0).at[0].set(2.3)
    assert float(ppo.time_to_collision(lidar, jnp.array([1.0, 0.0, 0.0]), 0.3)) == pytest.approx(2.0, rel=1e-5)
    assert float(ppo.time_to_collision(lidar, jnp.array([0.0, 0.0, 1.0]), 0.3)) == 10.0  # not moving


@pytest.mark.slow
def test_rollout_autoresets_and_metrics_sum():
    cfg = dataclasses.replace(ppo.default_config(), **SMALL, num_envs=16, unroll_length=25, num_minibatches=4,
                              update_epochs=2, total_steps=16 * 25 * 4, updates_per_chunk=4)
    trainer = ppo.make_trainer(cfg)
    assert trainer.loop.total_steps == 4 and trainer.samples_per_step == 400
    state = trainer.init(jax.random.PRNGKey(0))
    state, m = trainer.train_chunk(state, jax.random.PRNGKey(1), None)
    assert int(state.iteration) == 4 and not bool(jnp.any(state.env.done))  # finished envs restarted
    terms = sum(np.asarray(m[f"reward/{k}"]) for k in ppo.reward_terms(
        reached=jnp.zeros(1), goal_dist=jnp.zeros(1), next_goal_dist=jnp.zeros(1), collided=jnp.zeros(1),
        fell=jnp.zeros(1), command=jnp.zeros((1, 3)), prev_command=jnp.zeros((1, 3))))
    np.testing.assert_allclose(terms, np.asarray(m["reward/total"]), rtol=1e-4, atol=1e-5)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in m.values())
    params = trainer.policy_params(state)
    assert set(params) == {"net", "obs_norm"}
    assert trainer.policy_fn(params, jnp.zeros(75)).shape == (3,)


def _train_and_eval(privileged: bool, total_steps: int, capsys, random_baseline):
    from navlab.sim.evaluation import evaluate
    from navlab.sim.train.common import fit

    cfg = dataclasses.replace(ppo.default_config(privileged=privileged), **SMALL, num_envs=64,
                              total_steps=total_steps, updates_per_chunk=25)
    trainer = ppo.make_trainer(cfg)
    res = fit(trainer, jax.random.PRNGKey(0))
    ev = evaluate(trainer.policy_fn, res.params, episodes=EVAL_EPISODES)
    rb = random_baseline
    with capsys.disabled():
        print(f"\n[{trainer.kind}] {res.steps * cfg.steps_per_iteration} env steps in {res.wall_s:.0f} s: composite "
              f"{ev.composite:.1f} (random {rb.composite:.1f}), success@0.04 {ev.per_density[0.04]['success']:.2f} "
              f"(random {rb.per_density[0.04]['success']:.2f})")
    assert ev.composite > rb.composite + 20.0
    assert ev.per_density[0.04]["success"] > rb.per_density[0.04]["success"] + 0.3
    return res


@pytest.mark.slow
def test_ppo_learns_to_navigate(capsys, random_baseline):
    _train_and_eval(False, 400_000, capsys, random_baseline)


@pytest.mark.slow
def test_ppo_privileged_learns_to_navigate(capsys, random_baseline):
    _train_and_eval(True, 240_000, capsys, random_baseline)


@pytest.mark.slow
def test_ppo_resume_is_bit_identical(tmp_path):
    from navlab.sim.train.common import fit

    cfg = dataclasses.replace(ppo.default_config(), **SMALL, num_envs=8, unroll_length=10, num_minibatches=2,
                              update_epochs=1, total_steps=8 * 10 * 6, updates_per_chunk=2, checkpoint_every_chunks=1)
    trainer = ppo.make_trainer(cfg)
    full = fit(trainer, jax.random.PRNGKey(5))
    fit(trainer, jax.random.PRNGKey(5), checkpoint_dir=tmp_path, max_chunks=1)
    resumed = fit(trainer, jax.random.PRNGKey(5), checkpoint_dir=tmp_path, resume=True)
    for a, b in zip(jax.tree_util.tree_leaves(full.params), jax.tree_util.tree_leaves(resumed.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_privileged_config_checks():
    with pytest.raises(ConfigError, match="critic_extra_dim"):
        ppo.make_trainer(dataclasses.replace(ppo.default_config(privileged=True), critic_extra_dim=0))
    with pytest.raises(ConfigError, match="density"):
        ppo.make_trainer(dataclasses.replace(ppo.default_config(), density=0.08))


@pytest.mark.slow
@pytest.mark.parametrize("paradigm", ["ppo", "ppo-privileged"])
def test_pipeline_trains_and_loads_online_paradigms(tmp_path, paradigm):
    import logging
    from types import SimpleNamespace

    from navlab.lab import pipeline, trainers
    from navlab.lab.anchors import anchor_config
    from navlab.lab.workspace import ExperimentConfig

    small = trainers.trainer_config(anchor_config(paradigm, "small"))
    assert (small.total_steps, small.num_envs, small.privileged) == (400_000, 64, paradigm == "ppo-privileged")
    exp = ExperimentConfig(stream=paradigm, paradigm=paradigm, network={"hidden": [32, 32]},
                           reward={"stuck": -0.5},
                           trainer={"total_steps": 8 * 10 * 2, "num_envs": 8, "unroll_length": 10,
                                    "num_minibatches": 2, "update_epochs": 1, "updates_per_chunk": 2})
    cfg = trainers.trainer_config(exp)
    assert cfg.policy.hidden == (32, 32) and cfg.policy.head == "gaussian" and cfg.rewards.stuck == -0.5
    with pytest.raises(trainers.PipelineError, match="not fields"):
        trainers.trainer_config(exp.model_copy(update={"trainer": {"steps": 5}}))
    ctx = SimpleNamespace(spec={"config": exp.model_dump(mode="json"), "seed": 0, "data_job": None},
                          run_dir=tmp_path, progress=lambda *a, **k: None, artefact=lambda *a, **k: None,
                          log=logging.getLogger("test"))
    out = pipeline.train(ctx)
    assert out["steps"] == 2 and out["stop_reason"] == "completed"
    policy_fn, params, digest = trainers.load_policy(exp, out["checkpoint"])
    assert digest == out["checkpoint_hash"] and policy_fn(params, jnp.zeros(75)).shape == (3,)

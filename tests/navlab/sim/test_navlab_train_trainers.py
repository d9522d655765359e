"""Offline trainers (BC, trajectory, IQL) and the host loop: learning, resume, progress, bad input.

Synthetic datasets with a known optimal policy stand in for the expert data (the environment and
expert live in another branch): a* = (1.5 · lidar_0, 0.6 sin(π heading), 1.2 heading).
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim.checkpoints import read_checkpoint_meta
from navlab.sim.nets import CMD_HIGH, CMD_LOW, NetworkSpec, command_to_unit
from navlab.sim.train import bc, common, iql, trajectory
from navlab.sim.train.common import LoopConfig
from navlab.sim.errors import (CheckpointMismatchError, ConfigError, DatasetError, NavlabError, NonFiniteLossError,
                                 TrainingError)

TINY = NetworkSpec(hidden=(32, 32))


def make_obs(n, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0.0, 1.0, (n, 75)).astype(np.float32)
    obs[:, 1] = rng.uniform(-1.0, 1.0, n)
    obs[:, 66:] = rng.uniform(CMD_LOW, CMD_HIGH, (n, 3)).repeat(3, 0).reshape(n, 9)
    return obs


def expert(obs):
    return np.stack([1.5 * obs[:, 2], 0.6 * np.sin(np.pi * obs[:, 1]), 1.2 * obs[:, 1]], -1).astype(np.float32)


def expert_waypoints(obs):
    k = np.arange(1, 11, dtype=np.float32)[None, :]
    ang = obs[:, 1:2] * k / 10.0 * (math.pi / 2)
    dist = 0.3 * k * (0.5 + obs[:, 2:3])
    return np.stack([dist * np.cos(ang), dist * np.sin(ang)], -1).astype(np.float32)


def bc_config(**kw):
    base = dict(network=TINY, warmup_steps=50, batch_size=128, val_fraction=0.1,
                loop=LoopConfig(total_steps=1500, steps_per_chunk=250, patience=20))
    base.update(kw)
    return dataclasses.replace(bc.default_config(), **base)


BC_DATA = {"obs": make_obs(3000), "action": None}
BC_DATA["action"] = expert(BC_DATA["obs"])


def test_defaults_are_the_paper_hyperparameters():
    c = bc.default_config()
    assert (c.network.hidden, c.network.activation, c.learning_rate, c.warmup_steps, c.batch_size,
            c.loop.total_steps, c.loop.patience) == ((512, 256, 128), "swish", 1e-3, 3000, 512, 600_000, 20)
    t = trajectory.default_config()
    assert (t.learning_rate, t.min_lr_ratio, t.batch_size, t.network.waypoint_scale, t.pure_pursuit.lookahead_index,
            t.pure_pursuit.max_forward, t.pure_pursuit.max_yaw_rate) == (5e-3, 0.01, 1024, 5.0, 5, 0.75, 0.75)
    ta = trajectory.default_config("attention")
    assert (ta.network.encoder, ta.learning_rate, ta.batch_size) == ("attention", 1e-3, 512)
    q = iql.default_config()
    assert (q.networks.actor.hidden, q.networks.critic.hidden, q.networks.value.hidden) == ((256, 256), (256,) * 3, (256,) * 3)
    assert (q.learning_rate, q.warmup_steps, q.batch_size, q.expectile, q.beta, q.discount, q.target_update_rate,
            q.awr_clip, q.awr_max_weight) == (3e-4, 1000, 256, 0.7, 3.0, 0.99, 0.005, (0.0, 5.0), 20.0)
    assert bc.default_config() is not bc.default_config()


def test_schedule_warmup_then_cosine():
    s = common.make_schedule(1e-3, 100, 1100, min_lr_ratio=0.01)
    assert float(s(0)) == 0.0 and float(s(50)) == pytest.approx(5e-4)
    assert float(s(100)) == pytest.approx(1e-3)
    assert float(s(600)) == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5), rel=1e-4)  # half-way down the cosine
    assert float(s(1100)) == pytest.approx(1e-5)


@pytest.mark.slow
def test_bc_fits_expert_held_out(capsys):
    trainer = bc.make_trainer(bc_config(), BC_DATA)
    reports = []
    res = common.fit(trainer, jax.random.PRNGKey(0), progress=reports.append)
    baseline = float(np.sum(np.var(BC_DATA["action"], axis=0)))  # predicting the mean action
    with capsys.disabled():
        print(f"\n[bc] held-out MSE {res.best_val_loss:.4f} vs predict-the-mean {baseline:.4f}")
    assert res.stop_reason == "completed" and res.steps == 1500
    assert res.best_val_loss < 0.1 * baseline
    assert reports[-1].val_loss < reports[0].val_loss
    r = reports[-1]
    assert (r.kind, r.step, r.total_steps) == ("bc", 1500, 1500) and r.samples_per_s > 0 and r.eta_s == 0
    test_obs = make_obs(500, seed=5)
    cmd = jax.jit(trainer.policy_fn)(res.params, jnp.asarray(test_obs))
    assert cmd.shape == (500, 3)
    assert float(np.mean(np.sum((np.asarray(cmd) - expert(test_obs)) ** 2, -1))) < 0.1 * baseline


@pytest.mark.slow
def test_bc_categorical_head_learns():
    cfg = bc_config(network=NetworkSpec(hidden=(32, 32), head="categorical", n_bins=11),
                    loop=LoopConfig(total_steps=600, steps_per_chunk=300, patience=20))
    trainer = bc.make_trainer(cfg, BC_DATA)
    res = common.fit(trainer, jax.random.PRNGKey(0))
    assert res.history[-1]["val_loss"] < 3 * math.log(11) * 0.7  # below the uniform 3 log 11 = 7.19
    test_obs = make_obs(500, seed=5)
    cmd = np.asarray(trainer.policy_fn(res.params, jnp.asarray(test_obs)))
    baseline = float(np.sum(np.var(BC_DATA["action"], axis=0)))
    assert float(np.mean(np.sum((cmd - expert(test_obs)) ** 2, -1))) < 0.3 * baseline


@pytest.mark.slow
def test_trajectory_fits_waypoints_and_pure_pursuit_steers():
    obs = make_obs(3000, seed=1)
    data = {"obs": obs, "waypoints": expert_waypoints(obs)}
    cfg = dataclasses.replace(trajectory.default_config(), network=dataclasses.replace(
        trajectory.default_config().network, hidden=(32, 32)), learning_rate=3e-3, warmup_steps=50,
        batch_size=128, val_fraction=0.1, loop=LoopConfig(total_steps=1500, steps_per_chunk=500, patience=20))
    trainer = trajectory.make_trainer(cfg, data)
    res = common.fit(trainer, jax.random.PRNGKey(0))
    baseline = float(np.sum(np.var(data["waypoints"], axis=0)))
    print(f"[trajectory] held-out MSE {res.best_val_loss:.4f} vs predict-the-mean {baseline:.4f}")
    assert res.best_val_loss < 0.1 * baseline
    test = make_obs(200, seed=7)
    test[:, 0] = 0.5  # far from the goal: no slowdown
    cmd = np.asarray(trainer.policy_fn(res.params, jnp.asarray(test)))
    turning = np.abs(test[:, 1]) > 0.3
    assert np.mean(np.sign(cmd[turning, 2]) == np.sign(test[turning, 1])) > 0.95
    assert np.all(cmd[:, 0] <= 0.75 + 1e-6) and np.all(np.abs(cmd[:, 2]) <= 0.75 + 1e-6)


def test_pure_pursuit_hand_cases():
    pp = trajectory.PurePursuitConfig()
    wps = np.zeros((3, 10, 2), np.float32)
    wps[0, 5] = (1.0, 1.0)   # θ = π/4: vyaw = min(π/4, 0.75) = 0.75, vx = 0.75 cos(π/4) = 0.53033
    wps[1, 5] = (-1.0, 0.0)  # behind: θ = π, cos θ = −1 -> max(−1, MAF 0) = 0, vyaw = 0.75
    wps[2, 5] = (2.0, 0.0)   # straight ahead, 0.25 m from goal: vx = 0.75 · 0.25/0.5 = 0.375
    cmd = np.asarray(trajectory.pure_pursuit(jnp.asarray(wps), jnp.array([2.0, 2.0, 0.25]), pp))
    np.testing.assert_allclose(cmd, [[0.75 * math.cos(math.pi / 4), 0, 0.75], [0, 0, 0.75], [0.375, 0, 0]],
                               atol=1e-6)
    maf = trajectory.pure_pursuit(jnp.asarray(wps[1:2]), jnp.array([2.0]), dataclasses.replace(pp, maf=0.3))
    assert float(maf[0, 0]) == pytest.approx(0.225)  # 0.75 · MAF 0.3
    with pytest.raises(ConfigError, match="lookahead_index 10"):
        trajectory.make_policy_fn(trajectory.default_config().network, dataclasses.replace(pp, lookahead_index=10))


def _bandit(n, seed=0):
    """One-step MDP: half the actions are a*, half uniform; reward 10 exp(−‖u(a) − u(a*)‖² / 0.2)."""
    rng = np.random.default_rng(seed)
    obs = make_obs(n, seed)
    star = expert(obs)
    rand = rng.uniform(CMD_LOW, CMD_HIGH, (n, 3)).astype(np.float32)
    act = np.where((rng.uniform(size=n) < 0.5)[:, None], star, rand)
    d2 = np.sum((np.asarray(command_to_unit(act)) - np.asarray(command_to_unit(star))) ** 2, -1)
    return {"obs": obs, "action": act, "next_obs": obs, "done": np.ones(n, np.float32),
            "reward": (10.0 * np.exp(-d2 / 0.2)).astype(np.float32)}


def _iql_config(**kw):
    s = dict(hidden=(64, 64), activation="relu")
    nets = iql.IQLNetworks(actor=NetworkSpec(head="gaussian", **s),
                           critic=NetworkSpec(head="scalar", action_input=True, **s),
                           value=NetworkSpec(head="scalar", **s))
    base = dict(networks=nets, learning_rate=1e-3, warmup_steps=100,
                loop=LoopConfig(total_steps=2500, steps_per_chunk=500, patience=20))
    base.update(kw)
    return dataclasses.replace(iql.default_config(), **base)


@pytest.mark.slow
def test_iql_beats_behaviour_cloning_and_random_on_mixed_data(capsys):
    data = _bandit(6000)
    trainer = iql.make_trainer(_iql_config(), data)
    res = common.fit(trainer, jax.random.PRNGKey(0))
    bct = bc.make_trainer(bc_config(network=NetworkSpec(hidden=(64, 64)), val_fraction=0.0, batch_size=256,
                                    loop=LoopConfig(total_steps=2500, steps_per_chunk=500)),
                          {"obs": data["obs"], "action": data["action"]})
    bres = common.fit(bct, jax.random.PRNGKey(0))
    test = make_obs(2000, seed=11)
    target = np.asarray(command_to_unit(expert(test)))

    def err(cmd):
        return float(np.mean(np.sum((np.asarray(command_to_unit(cmd)) - target) ** 2, -1)))

    e_iql = err(trainer.policy_fn(res.params, jnp.asarray(test)))
    e_bc = err(bct.policy_fn(bres.params, jnp.asarray(test)))
    e_rand = err(np.random.default_rng(0).uniform(CMD_LOW, CMD_HIGH, (2000, 3)))
    with capsys.disabled():
        print(f"\n[iql] error to a* (unit box): IQL {e_iql:.3f}, BC on the same data {e_bc:.3f}, random {e_rand:.3f}")
    assert e_iql < 0.7 * e_bc and e_iql < 0.25 * e_rand


@pytest.mark.slow
def test_iql_reward_from_terms_and_checkpoint(tmp_path):
    n = 600
    obs = make_obs(n)
    data = {"obs": obs, "action": expert(obs), "next_obs": obs, "done": np.zeros(n, np.float32),
            "goal_dist": np.full(n, 2.0, np.float32), "next_goal_dist": np.full(n, 0.5, np.float32),
            "waypoint_dist": np.zeros(n, np.float32)}
    np.testing.assert_allclose(np.asarray(iql.compute_reward(data)), 15.75, rtol=1e-6)
    cfg = _iql_config(batch_size=32, warmup_steps=5, loop=LoopConfig(total_steps=40, steps_per_chunk=20, checkpoint_every_chunks=1))
    res = common.fit(iql.make_trainer(cfg, data), jax.random.PRNGKey(0), checkpoint_dir=tmp_path)
    assert res.stop_reason == "completed" and int(res.last_state.step) == 40
    meta = read_checkpoint_meta(tmp_path / "last.npz")
    assert meta["kind"] == "iql" and meta["network"]["critic"]["hidden"] == [64, 64]
    del data["waypoint_dist"]
    with pytest.raises(DatasetError, match="waypoint_dist"):
        iql.make_trainer(cfg, data)


def _leaves_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


@pytest.mark.slow
def test_resume_is_bit_identical_and_matches_pure_train(tmp_path):
    cfg = bc_config(val_fraction=0.0, batch_size=64,
                    loop=LoopConfig(total_steps=300, steps_per_chunk=50, checkpoint_every_chunks=2))
    trainer = bc.make_trainer(cfg, BC_DATA)
    key = jax.random.PRNGKey(3)
    full = common.fit(trainer, key)
    part = common.fit(trainer, key, checkpoint_dir=tmp_path, max_chunks=3)
    assert part.stop_reason == "interrupted" and part.steps == 150
    resumed = common.fit(trainer, key, checkpoint_dir=tmp_path, resume=True)
    assert resumed.steps == 300 and int(resumed.last_state.step) == 300
    assert _leaves_equal(full.last_state, resumed.last_state)
    state, metrics = bc.make_train(cfg, BC_DATA)(key)
    assert metrics["loss"].shape == (6, 50)
    np.testing.assert_allclose(np.asarray(jax.tree_util.tree_leaves(state.params)[0]),
                               np.asarray(jax.tree_util.tree_leaves(full.last_state.params)[0]), rtol=1e-5, atol=1e-6)
    # a finished run resumes to itself
    again = common.fit(trainer, key, checkpoint_dir=tmp_path, resume=True)
    assert again.stop_reason == "completed" and _leaves_equal(again.last_state, full.last_state)


def test_cancel_and_early_stopping():
    trainer = bc.make_trainer(bc_config(loop=LoopConfig(total_steps=1000, steps_per_chunk=100)), BC_DATA)
    res = common.fit(trainer, jax.random.PRNGKey(0), progress=lambda r: r.step >= 200)
    assert res.stop_reason == "cancelled" and res.steps == 200
    patient = bc.make_trainer(bc_config(loop=LoopConfig(total_steps=1000, steps_per_chunk=100, patience=2,
                                                        min_delta=1e9)), BC_DATA)
    res = common.fit(patient, jax.random.PRNGKey(0))
    # eval 1 sets the best; evals 2 and 3 do not beat it by 1e9 -> stop after 3 evaluations
    assert res.stop_reason == "early_stopping" and res.steps == 300 and res.best_step == 100
    assert int(res.state.step) == 100 and int(res.last_state.step) == 300


@pytest.mark.slow
def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    trainer = bc.make_trainer(bc_config(loop=LoopConfig(total_steps=500, steps_per_chunk=50,
                                                        checkpoint_every_chunks=100)), BC_DATA)

    def poisoned(state, key, data):  # the loss turns NaN in the third chunk
        new, m = trainer.train_chunk(state, key, data)
        return new, {"loss": jnp.where(new.step > 100, jnp.nan, m["loss"])}

    with pytest.raises(NonFiniteLossError) as err:
        common.fit(trainer._replace(train_chunk=poisoned), jax.random.PRNGKey(0), checkpoint_dir=tmp_path)
    msg = str(err.value)
    assert "non-finite ['loss'] between steps 100 and 150" in msg and "last.npz" in msg and "step 100" in msg
    assert int(err.value.last_good_state.step) == 100
    meta = read_checkpoint_meta(tmp_path / "last.npz")
    assert meta["metrics"]["loop"]["chunk"] == 2 and meta["metrics"]["loop"]["stop_reason"] == "non_finite"
    # a real divergence: an absurd learning rate
    wild = bc.make_trainer(bc_config(learning_rate=1e38, warmup_steps=0,
                                     loop=LoopConfig(total_steps=100, steps_per_chunk=50)), BC_DATA)
    with pytest.raises(NonFiniteLossError, match=r"1e\+38"):
        common.fit(wild, jax.random.PRNGKey(0))


def test_bad_hyperparameters():
    with pytest.raises(ConfigError, match=r"learning_rate -0.001 must be a positive"):
        bc.make_trainer(bc_config(learning_rate=-1e-3), BC_DATA)
    with pytest.raises(ConfigError, match=r"batch_size 5000 must be in \[1, 2700\]"):
        bc.make_trainer(bc_config(batch_size=5000), BC_DATA)
    with pytest.raises(ConfigError, match="warmup_steps"):
        bc.make_trainer(bc_config(warmup_steps=10**7), BC_DATA)
    with pytest.raises(ConfigError, match="expectile"):
        iql.make_trainer(_iql_config(expectile=1.5), _bandit(100))
    with pytest.raises(ConfigError, match="batch_size 256"):
        iql.make_trainer(_iql_config(), _bandit(100))
    with pytest.raises(ConfigError, match="head"):
        bc.make_trainer(bc_config(network=NetworkSpec(head="waypoints")), BC_DATA)
    assert issubclass(ConfigError, NavlabError) and issubclass(ConfigError, ValueError)
    assert issubclass(NonFiniteLossError, TrainingError) and issubclass(TrainingError, NavlabError)


def test_bad_datasets():
    with pytest.raises(DatasetError, match=r"shape \[3000, 74\]; expected \[N, 75\]"):
        bc.make_trainer(bc_config(), {"obs": BC_DATA["obs"][:, :74], "action": BC_DATA["action"]})
    with pytest.raises(DatasetError, match=r"lacks key\(s\) \['action'\]"):
        bc.make_trainer(bc_config(), {"obs": BC_DATA["obs"]})
    with pytest.raises(DatasetError, match="rows"):
        bc.make_trainer(bc_config(), {"obs": BC_DATA["obs"], "action": BC_DATA["action"][:10]})
    bad = BC_DATA["obs"].copy()
    bad[3, 7] = np.nan
    with pytest.raises(DatasetError, match="NaN"):
        bc.make_trainer(bc_config(), {"obs": bad, "action": BC_DATA["action"]})
    with pytest.raises(DatasetError, match="waypoints"):
        trajectory.make_trainer(trajectory.default_config(), {"obs": BC_DATA["obs"]})


def test_resume_from_another_network_refused(tmp_path):
    cfg = bc_config(val_fraction=0.0, warmup_steps=5, loop=LoopConfig(total_steps=20, steps_per_chunk=10))
    common.fit(bc.make_trainer(cfg, BC_DATA), jax.random.PRNGKey(0), checkpoint_dir=tmp_path)
    other = bc.make_trainer(dataclasses.replace(cfg, network=NetworkSpec(hidden=(16,))), BC_DATA)
    with pytest.raises(CheckpointMismatchError, match=r"network.hidden: checkpoint has \[32, 32\], expected \[16\]"):
        common.fit(other, jax.random.PRNGKey(0), checkpoint_dir=tmp_path, resume=True)
    with pytest.raises(ConfigError, match="resume=True needs an existing checkpoint"):
        common.fit(other, jax.random.PRNGKey(0), checkpoint_dir=tmp_path / "empty", resume=True)


@pytest.mark.slow
def test_paper_networks_run_a_few_steps():
    """The real (512, 256, 128) BC network and the attention trajectory network, a few steps each."""
    obs = make_obs(600)
    cfg = dataclasses.replace(bc.default_config(), warmup_steps=5, val_fraction=0.0,
                              loop=LoopConfig(total_steps=10, steps_per_chunk=5))
    res = common.fit(bc.make_trainer(cfg, {"obs": obs, "action": expert(obs)}), jax.random.PRNGKey(0))
    assert len(res.history) == 2 and res.history[1]["loss"] < res.history[0]["loss"] * 1.5
    tcfg = dataclasses.replace(trajectory.default_config("attention"), batch_size=32, warmup_steps=2,
                               val_fraction=0.1, loop=LoopConfig(total_steps=4, steps_per_chunk=2))
    tr = trajectory.make_trainer(tcfg, {"obs": obs, "waypoints": expert_waypoints(obs)})
    res = common.fit(tr, jax.random.PRNGKey(0))
    assert res.best_val_loss is not None and np.isfinite(res.best_val_loss)
    assert tr.policy_fn(res.params, jnp.asarray(obs[:3])).shape == (3, 3)

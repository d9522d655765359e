"""Seeds in one program: each seed of ``fit_seeds`` is the run ``fit(trainer, key_i)`` would make.

Tiny networks on synthetic data (BC, IQL) and a tiny PPO on the environment: same number of steps,
same stop step and reason, params allclose; a stopped seed stays frozen while its siblings go on.
"""

import dataclasses

import jax
import numpy as np
import pytest

from navlab.sim.nets import CMD_HIGH, CMD_LOW, NetworkSpec
from navlab.sim.train import bc, iql, ppo
from navlab.sim.train.common import LoopConfig, fit
from navlab.sim.train.seeds import fit_seeds

KEYS = [jax.random.PRNGKey(s) for s in (1, 2, 3)]


def _obs(n, rng):
    obs = rng.uniform(0.0, 1.0, (n, 75)).astype(np.float32)
    obs[:, 1] = rng.uniform(-1.0, 1.0, n)
    obs[:, 66:] = rng.uniform(CMD_LOW, CMD_HIGH, (n, 3)).repeat(3, 0).reshape(n, 9)
    return obs


def _bc_data(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    obs = _obs(n, rng)
    act = np.stack([1.5 * obs[:, 2], 0.6 * np.sin(np.pi * obs[:, 1]), 1.2 * obs[:, 1]], -1).astype(np.float32)
    # label noise, so the held-out loss stops improving and early stopping fires at seed-dependent steps
    return {"obs": obs, "action": act + rng.normal(0, 0.3, act.shape).astype(np.float32)}


def _assert_same(single, multi, rtol=1e-4, atol=1e-5):
    assert (multi.steps, multi.best_step, multi.stop_reason) == (single.steps, single.best_step, single.stop_reason)
    assert len(multi.history) == len(single.history)
    np.testing.assert_allclose([h["loss"] for h in multi.history], [h["loss"] for h in single.history],
                               rtol=rtol, atol=atol)
    if single.best_val_loss is not None:
        assert multi.best_val_loss == pytest.approx(single.best_val_loss, rel=rtol, abs=atol)
    for a, b in zip(jax.tree_util.tree_leaves(single.params), jax.tree_util.tree_leaves(multi.params), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=rtol, atol=atol)


@pytest.mark.slow
def test_bc_seeds_equal_their_single_runs_and_stop_on_their_own():
    cfg = dataclasses.replace(bc.default_config(), network=NetworkSpec(hidden=(32, 32)), warmup_steps=10,
                              learning_rate=3e-3, batch_size=32, val_fraction=0.2,
                              loop=LoopConfig(total_steps=4000, steps_per_chunk=25, patience=4))
    trainer = bc.make_trainer(cfg, _bc_data(400))  # seeds 1, 2, 3 stop at steps 200, 225, 250
    singles = [fit(trainer, k) for k in KEYS]
    reports = []
    multi = fit_seeds(trainer, KEYS, progress=lambda r: reports.append(r))
    for s, m in zip(singles, multi, strict=True):
        _assert_same(s, m)
    assert all(s.stop_reason == "early_stopping" for s in singles)
    # the seeds stop at different steps and the loop ran until the last of them stopped
    assert len({s.steps for s in singles}) > 1
    assert reports[-1].step == max(s.steps for s in singles)
    assert reports[0].metrics["seeds_active"] == 3 and reports[-1].metrics["seeds_active"] == 1


@pytest.mark.slow
def test_iql_seeds_equal_their_single_runs():
    rng = np.random.default_rng(1)
    n = 1500
    obs = _obs(n, rng)
    data = {"obs": obs, "action": rng.uniform(CMD_LOW, CMD_HIGH, (n, 3)).astype(np.float32),
            "next_obs": _obs(n, rng), "done": (rng.uniform(size=n) < 0.1).astype(np.float32),
            "reward": rng.normal(size=n).astype(np.float32)}
    s = dict(hidden=(32, 32), activation="relu")
    nets = iql.IQLNetworks(actor=NetworkSpec(head="gaussian", **s), critic=NetworkSpec(head="scalar", action_input=True, **s),
                           value=NetworkSpec(head="scalar", **s))
    cfg = dataclasses.replace(iql.default_config(), networks=nets, warmup_steps=10, batch_size=64, val_fraction=0.2,
                              learning_rate=1e-3, loop=LoopConfig(total_steps=600, steps_per_chunk=50, patience=2))
    trainer = iql.make_trainer(cfg, data)
    for single, multi in zip([fit(trainer, k) for k in KEYS], fit_seeds(trainer, KEYS), strict=True):
        _assert_same(single, multi, rtol=2e-4, atol=2e-5)


@pytest.mark.slow
def test_cancel_stops_every_seed():
    cfg = dataclasses.replace(bc.default_config(), network=NetworkSpec(hidden=(16,)), warmup_steps=5, batch_size=32,
                              loop=LoopConfig(total_steps=1000, steps_per_chunk=20, patience=100))
    trainer = bc.make_trainer(cfg, _bc_data(500))
    res = fit_seeds(trainer, KEYS[:2], progress=lambda r: r.step >= 60)
    assert [(r.stop_reason, r.steps) for r in res] == [("cancelled", 60), ("cancelled", 60)]


@pytest.mark.slow
def test_ppo_seeds_equal_their_single_runs():
    # each seed's envs are its own: the rollout is vmapped with the learner
    cfg = dataclasses.replace(ppo.default_config(), policy=NetworkSpec(hidden=(32,), head="gaussian"),
                              value=NetworkSpec(hidden=(32,), head="scalar"), num_envs=8, unroll_length=10,
                              num_minibatches=2, update_epochs=1, total_steps=8 * 10 * 4, updates_per_chunk=2)
    trainer = ppo.make_trainer(cfg)
    multi = fit_seeds(trainer, KEYS[:2])
    for single, m in zip([fit(trainer, k) for k in KEYS[:2]], multi, strict=True):
        _assert_same(single, m, rtol=1e-3, atol=1e-4)
        assert single.steps == 4

"""Loss functions of navlab.sim.losses on hand-computed cases (arithmetic in the comments)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim import losses


def test_bc_mse_sums_dims_and_averages_rows():
    # rows: 1² = 1 and 2² = 4 -> mean 2.5
    pred = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    assert float(losses.bc_mse(pred, jnp.zeros_like(pred))) == pytest.approx(2.5)


def test_trajectory_mse_sums_waypoints_and_xy():
    # one row, waypoints (1, 1) and (0, 2): 1 + 1 + 0 + 4 = 6
    pred = jnp.array([[[1.0, 1.0], [0.0, 2.0]]])
    assert float(losses.trajectory_mse(pred, jnp.zeros_like(pred))) == pytest.approx(6.0)


def test_categorical_bc_loss_uniform_logits():
    # uniform over 3 bins: −log(1/3) per component, 3 components -> 3 log 3
    logits = jnp.zeros((2, 3, 3))
    target = jnp.array([[0.0, 0.0, 0.0], [1.5, 0.6, -1.2]])
    assert float(losses.categorical_bc_loss(logits, target)) == pytest.approx(3 * math.log(3), rel=1e-6)


def test_expectile_loss():
    # u = (2, −1), τ = 0.7: 0.7·4 = 2.8 and 0.3·1 = 0.3 -> mean 1.55
    assert float(losses.expectile_loss(jnp.array([2.0, -1.0]), 0.7)) == pytest.approx(1.55)


def test_awr_weights_clip_and_cap():
    # clip(A, 0, 5) = (0, 0, 0.1, 1, 5); exp(3·) = (1, 1, e^0.3 = 1.3498588, e^3 = 20.0855, e^15);
    # capped at 20 -> (1, 1, 1.3498588, 20, 20)
    w = losses.awr_weights(jnp.array([-1.0, 0.0, 0.1, 1.0, 10.0]), beta=3.0, clip=(0.0, 5.0), max_weight=20.0)
    np.testing.assert_allclose(np.asarray(w), [1.0, 1.0, 1.3498588, 20.0, 20.0], rtol=1e-6)


def test_awr_actor_loss():
    # −mean(w · logp) = −(2·(−1) + 1·(−3)) / 2 = 2.5
    assert float(losses.awr_actor_loss(jnp.array([-1.0, -3.0]), jnp.array([2.0, 1.0]))) == pytest.approx(2.5)


def test_td_target_and_double_q():
    # r + γ(1 − d)V' = 1 + 0.99·2 = 2.98; with done: 1
    y = losses.td_target(jnp.array([1.0, 1.0]), jnp.array([0.0, 1.0]), jnp.array([2.0, 2.0]), 0.99)
    np.testing.assert_allclose(np.asarray(y), [2.98, 1.0], rtol=1e-6)
    # q1 = (1, 2), q2 = (0, 0), y = (1, 1): mean(0, 1) + mean(1, 1) = 0.5 + 1 = 1.5
    q = losses.double_q_loss(jnp.array([1.0, 2.0]), jnp.zeros(2), jnp.ones(2))
    assert float(q) == pytest.approx(1.5)


def test_soft_update():
    # 0.005·1 + 0.995·0 = 0.005; 0.005·0 + 0.995·2 = 1.99
    out = losses.soft_update({"a": jnp.zeros(2), "b": jnp.full(1, 2.0)}, {"a": jnp.ones(2), "b": jnp.zeros(1)}, 0.005)
    np.testing.assert_allclose(np.asarray(out["a"]), [0.005, 0.005], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out["b"]), [1.99], rtol=1e-6)


def test_iql_reward_terms():
    # row 0: d = 2, d' = 0.5 ≤ 0.51 -> sparse 10, dense 0.5·1.5 = 0.75, path 5·e^0 = 5 -> 15.75
    # row 1: d = 3, d' = 3.2 -> sparse 0, dense 0.5·(−0.2) = −0.1, path 5·e^{−ln 2} = 2.5 -> 2.4
    t = losses.iql_reward_terms(jnp.array([2.0, 3.0]), jnp.array([0.5, 3.2]), jnp.array([0.0, math.log(2.0)]))
    np.testing.assert_allclose(np.asarray(t["sparse"]), [10.0, 0.0])
    np.testing.assert_allclose(np.asarray(t["dense"]), [0.75, -0.1], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(t["path"]), [5.0, 2.5], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(sum(t.values())), [15.75, 2.4], rtol=1e-5)


def test_gae_no_done():
    # γ = λ = 0.5, r = (1, 2, 3), V = (0.5, 1, 1.5), V(s_3) = 2
    # δ2 = 3 + 0.5·2 − 1.5 = 2.5;  A2 = 2.5
    # δ1 = 2 + 0.5·1.5 − 1 = 1.75; A1 = 1.75 + 0.25·2.5 = 2.375
    # δ0 = 1 + 0.5·1 − 0.5 = 1;    A0 = 1 + 0.25·2.375 = 1.59375;  targets = A + V
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [1.0], [1.5]])
    adv, tgt = losses.gae(r, v, jnp.zeros((3, 1)), jnp.array([2.0]), gamma=0.5, lam=0.5)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [1.59375, 2.375, 2.5], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(tgt[:, 0]), [2.09375, 3.375, 4.0], rtol=1e-6)


def test_gae_done_cuts_bootstrap():
    # done at t = 1: δ1 = 2 − 1 = 1, A1 = 1 (nothing carried from t = 2); A0 = 1 + 0.25·1 = 1.25
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [1.0], [1.5]])
    adv, _ = losses.gae(r, v, jnp.array([[0.0], [1.0], [0.0]]), jnp.array([2.0]), gamma=0.5, lam=0.5)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [1.25, 1.0, 2.5], rtol=1e-6)


def test_gae_batch_columns_independent():
    r = jnp.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    v = jnp.array([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0]])
    adv, _ = losses.gae(r, v, jnp.zeros((3, 2)), jnp.array([2.0, 0.0]), gamma=0.5, lam=0.5)
    np.testing.assert_allclose(np.asarray(adv[:, 1]), 0.0)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [1.59375, 2.375, 2.5], rtol=1e-6)


def test_ppo_loss_hand_case():
    # ratio = (1.5, 0.5), A = (1, −1), ε = 0.2:
    # unclipped (1.5, −0.5), clipped (1.2·1, 0.8·−1) = (1.2, −0.8); min -> (1.2, −0.8); policy = −0.2
    # V = (1, 0), V_old = (0.5, 0), R = (2, 1): V_clip = (0.7, 0); max((1, 1), (1.69, 1)) = (1.69, 1)
    # value = 0.5·mean = 0.6725; total = −0.2 + 0.5·0.6725 − 0.01·1 = 0.12625
    total, m = losses.ppo_loss(
        jnp.log(jnp.array([1.5, 0.5])), jnp.zeros(2), jnp.array([1.0, -1.0]),
        jnp.array([1.0, 0.0]), jnp.array([0.5, 0.0]), jnp.array([2.0, 1.0]), jnp.ones(2),
        clip_eps=0.2, value_coef=0.5, entropy_coef=0.01, normalize_advantages=False)
    assert float(m["policy_loss"]) == pytest.approx(-0.2, rel=1e-6)
    assert float(m["value_loss"]) == pytest.approx(0.6725, rel=1e-6)
    assert float(total) == pytest.approx(0.12625, rel=1e-5)
    assert float(m["clip_fraction"]) == 1.0


def test_ppo_loss_unclipped_value_and_identity_ratio():
    # ratio 1 everywhere: policy = −mean(A) = −0.5; value = 0.5·mean((1−2)², (0−1)²) = 0.5
    total, m = losses.ppo_loss(jnp.zeros(2), jnp.zeros(2), jnp.array([1.0, 0.0]), jnp.array([1.0, 0.0]),
                               jnp.zeros(2), jnp.array([2.0, 1.0]), jnp.zeros(2), clip_value=False,
                               normalize_advantages=False, value_coef=1.0, entropy_coef=0.0)
    assert float(m["policy_loss"]) == pytest.approx(-0.5)
    assert float(m["value_loss"]) == pytest.approx(0.5)
    assert float(m["approx_kl"]) == pytest.approx(0.0)
    assert float(total) == pytest.approx(0.0)

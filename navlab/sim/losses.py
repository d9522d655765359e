"""Loss functions of navlab's trainers: pure functions of arrays, no networks inside.

Imitation: :func:`bc_mse`, :func:`trajectory_mse`, :func:`categorical_bc_loss`.
Offline RL (IQL, Kostrikov et al. 2022): :func:`expectile_loss`, :func:`awr_weights`,
:func:`awr_actor_loss`, :func:`td_target`, :func:`double_q_loss`, :func:`soft_update`,
:func:`iql_reward_terms` (paper appendix B "Reward function").
Online RL (PPO): :func:`gae`, :func:`ppo_loss`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from navlab.sim.nets import command_to_bin

# --------------------------------------------------------------------------- imitation


def bc_mse(pred: jax.Array, target: jax.Array) -> jax.Array:
    """E‖π(o) − a*‖²: squared error summed over the last axis, mean over the batch. [B, 3] -> []."""
    return jnp.mean(jnp.sum(jnp.square(pred - target), axis=-1))


def trajectory_mse(pred: jax.Array, target: jax.Array) -> jax.Array:
    """E‖f(o) − τ*‖²: squared error summed over waypoints and xy, mean over the batch.

    pred, target: [B, W, 2] metres -> [].
    """
    return jnp.mean(jnp.sum(jnp.square(pred - target), axis=(-2, -1)))


def categorical_bc_loss(logits: jax.Array, target: jax.Array) -> jax.Array:
    """Cross-entropy to each command component's nearest bin, summed over the 3 components.

    logits: [B, 3, n_bins]; target: [B, 3] commands in physical units -> [].
    """
    idx = command_to_bin(target, logits.shape[-1])
    logp = jax.nn.log_softmax(logits, axis=-1)
    picked = jnp.take_along_axis(logp, idx[..., None], axis=-1)[..., 0]
    return -jnp.mean(jnp.sum(picked, axis=-1))


# --------------------------------------------------------------------------- IQL


def expectile_loss(diff: jax.Array, expectile: float = 0.7) -> jax.Array:
    """Mean of L²_τ(u) = |τ − 1(u < 0)| u² over diff u = Q(s, a) − V(s). [B] -> []."""
    weight = jnp.where(diff < 0, 1.0 - expectile, expectile)
    return jnp.mean(weight * jnp.square(diff))


def awr_weights(advantage: jax.Array, beta: float = 3.0, clip: tuple[float, float] = (0.0, 5.0),
                max_weight: float = 20.0) -> jax.Array:
    """AWR weights min(exp(β · clip(A, lo, hi)), max_weight), gradient stopped. [B] -> [B]."""
    a = jnp.clip(advantage, clip[0], clip[1])
    return jax.lax.stop_gradient(jnp.minimum(jnp.exp(beta * a), max_weight))


def awr_actor_loss(log_prob: jax.Array, weights: jax.Array) -> jax.Array:
    """−E[w · log π(a|s)] with the weights [B] treated as constants. log_prob [B] -> []."""
    return -jnp.mean(jax.lax.stop_gradient(weights) * log_prob)


def td_target(reward: jax.Array, done: jax.Array, next_value: jax.Array, gamma: float) -> jax.Array:
    """r + γ (1 − done) V(s'), gradient stopped. All [B] -> [B]."""
    return jax.lax.stop_gradient(reward + gamma * (1.0 - done) * next_value)


def double_q_loss(q1: jax.Array, q2: jax.Array, target: jax.Array) -> jax.Array:
    """E[(Q1 − y)²] + E[(Q2 − y)²] for the two critics against one TD target y. [B] -> []."""
    return jnp.mean(jnp.square(q1 - target)) + jnp.mean(jnp.square(q2 - target))


def soft_update(target: Any, online: Any, tau: float = 0.005) -> Any:
    """Polyak average: target ← τ · online + (1 − τ) · target, leaf by leaf."""
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def iql_reward_terms(goal_dist: jax.Array, next_goal_dist: jax.Array, waypoint_dist: jax.Array, *,
                     goal_radius: float = 0.51, sparse_bonus: float = 10.0, dense_scale: float = 0.5,
                     path_scale: float = 5.0) -> dict[str, jax.Array]:
    """Named reward terms of the offline-RL reward (paper appendix B), each [N].

    sparse = 10 if d(s') ≤ 0.51 m else 0; dense = 0.5 (d(s) − d(s')); path = 5 exp(−d_waypoint).
    Distances in metres. The reward is the sum of the terms.
    """
    return {
        "sparse": jnp.where(next_goal_dist <= goal_radius, sparse_bonus, 0.0),
        "dense": dense_scale * (goal_dist - next_goal_dist),
        "path": path_scale * jnp.exp(-waypoint_dist),
    }


# --------------------------------------------------------------------------- PPO


def gae(rewards: jax.Array, values: jax.Array, dones: jax.Array, last_value: jax.Array,
        gamma: float = 0.997, lam: float = 0.97) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over a rollout, time-major.

    rewards, values, dones: [T, B] (done_t = the episode ended at step t, so V(s_{t+1}) is not
    bootstrapped); last_value: [B] = V(s_T). Returns (advantages [T, B], value targets [T, B]):

        δ_t = r_t + γ (1 − d_t) V_{t+1} − V_t,   A_t = δ_t + γ λ (1 − d_t) A_{t+1},   target = A + V.
    """
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)

    def step(carry, xs):
        r, v, nv, d = xs
        delta = r + gamma * (1.0 - d) * nv - v
        adv = delta + gamma * lam * (1.0 - d) * carry
        return adv, adv

    _, adv = jax.lax.scan(step, jnp.zeros_like(last_value), (rewards, values, next_values, dones),
                          reverse=True)
    return adv, adv + values


def ppo_loss(log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array,
             values: jax.Array, old_values: jax.Array, returns: jax.Array, entropy: jax.Array, *,
             clip_eps: float = 0.15, value_coef: float = 0.5, entropy_coef: float = 0.003,
             normalize_advantages: bool = True, clip_value: bool = True) -> tuple[jax.Array, dict]:
    """PPO clipped surrogate + value loss − entropy bonus over a minibatch (all inputs [B]).

    ratio = exp(log π − log π_old); policy loss = −E[min(ratio A, clip(ratio, 1 ± ε) A)];
    value loss = ½ E[max((V − R)², (V_clip − R)²)] with V_clip = V_old + clip(V − V_old, ±ε)
    (or ½ E[(V − R)²] without clipping); total = policy + value_coef · value − entropy_coef · H.
    Returns (total [], metrics dict of scalars).
    """
    if normalize_advantages:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    unclipped = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages
    policy_loss = -jnp.mean(jnp.minimum(unclipped, clipped))
    if clip_value:
        v_clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
        value_loss = 0.5 * jnp.mean(jnp.maximum(jnp.square(values - returns),
                                                jnp.square(v_clipped - returns)))
    else:
        value_loss = 0.5 * jnp.mean(jnp.square(values - returns))
    ent = jnp.mean(entropy)
    total = policy_loss + value_coef * value_loss - entropy_coef * ent
    metrics = {
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "entropy": ent,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }
    return total, metrics

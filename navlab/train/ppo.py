"""PPO's environment-independent core: actor-critic, acting, reward terms, the update on a rollout.

The environment (issue 5) is not part of this module; what is here is everything PPO needs that
does not touch it, so the online trainer is a thin ``train_chunk`` that alternates

    rollout: lax.scan over ``unroll_length`` steps of ``act`` + ``env.step`` on ``num_envs``
             vmapped environments -> :class:`Rollout` [T, B]
    update:  :func:`PPOLearner.update` (GAE, then ``update_epochs`` × ``num_minibatches`` clipped
             PPO steps) -> new state, metrics

and plugs into :func:`navlab.train.common.fit` as a ``Trainer`` (``samples_per_step`` = T · B).

Policy: MLP (512, 256, 128) Swish, Gaussian in the unit command box (tanh mean, state-independent
log-std); the sampled unit action is clipped to [-1, 1] and rescaled to the command ranges.
Value: MLP (512, 256, 128). Privileged critic: ``critic_extra_dim`` > 0 feeds extra inputs (e.g.
the planner's 10 waypoints, 20 values) to the value network only.
Defaults: paper appendix B (lr 3e-4, ε 0.15, entropy 0.003, γ 0.997, λ 0.97, 512 envs, unroll 25,
8 updates per batch).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from navlab.losses import gae, ppo_loss
from navlab.nets import (OBS_DIM, NetworkSpec, clip_command, gaussian_entropy, gaussian_log_prob,
                         make_network, normalize, normalizer_identity, unit_to_command)
from navlab.train.common import make_optimizer, pytree_dataclass
from navlab.train.errors import ConfigError

KIND = "ppo"


@dataclasses.dataclass(frozen=True)
class PPORewardScales:
    """Scales of the PPO reward terms (paper appendix B; the optional ones default to 0 = off)."""

    goal: float = 250.0
    progress: float = 50.0
    collision: float = -10.0
    fall: float = -50.0
    smoothness: float = -1.0
    backward: float = 0.0
    time_to_collision: float = 0.0
    stuck: float = 0.0
    waypoint_progress: float = 0.0


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (defaults: paper appendix B)."""

    policy: NetworkSpec = NetworkSpec(hidden=(512, 256, 128), activation="swish", head="gaussian")
    value: NetworkSpec = NetworkSpec(hidden=(512, 256, 128), activation="swish", head="scalar")
    critic_extra_dim: int = 0
    learning_rate: float = 3e-4
    warmup_steps: int = 0
    min_lr_ratio: float = 1.0
    grad_clip: float | None = 0.5
    total_updates: int = 10**9
    clip_eps: float = 0.15
    entropy_coef: float = 0.003
    value_coef: float = 0.5
    discount: float = 0.997
    gae_lambda: float = 0.97
    num_envs: int = 512
    unroll_length: int = 25
    update_epochs: int = 8
    num_minibatches: int = 4
    normalize_advantages: bool = True
    rewards: PPORewardScales = PPORewardScales()

    def validate(self) -> "PPOConfig":
        """Raise :class:`ConfigError` on an out-of-range value; return self."""
        if self.policy.head != "gaussian" or self.value.head != "scalar":
            raise ConfigError(f"PPO needs policy head 'gaussian' and value head 'scalar', got "
                              f"{self.policy.head!r} and {self.value.head!r}")
        for name in ("num_envs", "unroll_length", "update_epochs", "num_minibatches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} {getattr(self, name)!r} must be ≥ 1")
        if (self.num_envs * self.unroll_length) % self.num_minibatches:
            raise ConfigError(f"num_envs × unroll_length = {self.num_envs * self.unroll_length} must be "
                              f"divisible by num_minibatches {self.num_minibatches}")
        if not 0 < self.clip_eps < 1:
            raise ConfigError(f"clip_eps {self.clip_eps!r} must be in (0, 1); the paper uses 0.15")
        if not (0 <= self.discount <= 1 and 0 <= self.gae_lambda <= 1):
            raise ConfigError(f"discount {self.discount!r} and gae_lambda {self.gae_lambda!r} must be in [0, 1]")
        if self.critic_extra_dim < 0:
            raise ConfigError(f"critic_extra_dim {self.critic_extra_dim!r} must be ≥ 0")
        return self


def default_config() -> PPOConfig:
    """The paper's PPO configuration (a fresh frozen object; derive with dataclasses.replace)."""
    return PPOConfig()


def reward_terms(*, reached: jax.Array, goal_dist: jax.Array, next_goal_dist: jax.Array,
                 collided: jax.Array, fell: jax.Array, command: jax.Array, prev_command: jax.Array,
                 time_to_collision: jax.Array | None = None, stuck: jax.Array | None = None,
                 waypoint_progress: jax.Array | None = None,
                 scales: PPORewardScales = PPORewardScales()) -> dict[str, jax.Array]:
    """Named, scaled PPO reward terms [B] (sum them for the reward; log each as reward/<name>).

    goal = 250·reached; progress = 50 (d − d'); collision = −10·collided; fall = −50·fell;
    smoothness = −1 ‖c_t − c_{t−1}‖²; backward = scale · max(−vx, 0) (vx ≥ 0 in the pinned
    command box, so 0 unless the box is widened); time_to_collision = scale · exp(−ttc);
    stuck = scale · stuck; waypoint_progress = scale · progress along the planner's path.
    """
    zero = jnp.zeros_like(goal_dist)
    f = lambda x: zero if x is None else jnp.asarray(x, jnp.float32)  # noqa: E731
    return {
        "goal": scales.goal * f(reached),
        "progress": scales.progress * (goal_dist - next_goal_dist),
        "collision": -abs(scales.collision) * f(collided),
        "fall": -abs(scales.fall) * f(fell),
        "smoothness": -abs(scales.smoothness) * jnp.sum(jnp.square(command - prev_command), axis=-1),
        "backward": -abs(scales.backward) * jnp.maximum(-command[..., 0], 0.0),
        "time_to_collision": -abs(scales.time_to_collision) * (zero if time_to_collision is None
                                                               else jnp.exp(-time_to_collision)),
        "stuck": -abs(scales.stuck) * f(stuck),
        "waypoint_progress": scales.waypoint_progress * f(waypoint_progress),
    }


class Rollout(NamedTuple):
    """One rollout, time-major: every field [T, B, ...].

    obs [T, B, 75]; critic_obs [T, B, 75 + extra] (the value net's input); action [T, B, 3]
    (the sampled unit-box action, before clipping); log_prob, value, reward, done [T, B].
    """

    obs: jax.Array
    critic_obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array


@pytree_dataclass
class PPOState:
    """Loop carry of PPO: params {"policy", "value", "obs_norm"}; optax state; updates done."""

    params: Any
    opt_state: Any
    step: jax.Array


class PPOLearner(NamedTuple):
    """PPO's pure functions (see the module docstring)."""

    config: PPOConfig
    init: Callable[[jax.Array], PPOState]
    act: Callable[..., tuple]
    value: Callable[[Any, jax.Array], jax.Array]
    update: Callable[[PPOState, Rollout, jax.Array, jax.Array], tuple[PPOState, dict]]
    policy_fn: Callable[[Any, jax.Array], jax.Array]


def make_policy_fn(spec: NetworkSpec = PPOConfig().policy) -> Callable[[Any, jax.Array], jax.Array]:
    """Deterministic policy_fn(params, obs [B, 75]) -> command [B, 3] (the Gaussian's mean)."""
    net = make_network(spec)

    def policy_fn(params, obs):
        mean, _ = net.apply(params["policy"], normalize(params["obs_norm"], obs))
        return clip_command(unit_to_command(mean))

    return policy_fn


def make_learner(config: PPOConfig) -> PPOLearner:
    """Build PPO's init / act / update for ``config`` (validated)."""
    config.validate()
    value_spec = dataclasses.replace(config.value, obs_dim=OBS_DIM + config.critic_extra_dim)
    pi, vf = make_network(config.policy), make_network(value_spec)
    optimizer = make_optimizer(config.learning_rate, config.warmup_steps, config.total_updates,
                               config.min_lr_ratio, config.grad_clip)

    def init(key: jax.Array) -> PPOState:
        k_pi, k_v = jax.random.split(key)
        params = {"policy": pi.init(k_pi), "value": vf.init(k_v), "obs_norm": normalizer_identity()}
        trainable = {"policy": params["policy"], "value": params["value"]}
        return PPOState(params=params, opt_state=optimizer.init(trainable), step=jnp.zeros((), jnp.int32))

    def value(params, critic_obs):
        return vf.apply(params["value"], critic_obs)

    def act(params, obs: jax.Array, critic_obs: jax.Array, key: jax.Array):
        """Sample: returns (command [B, 3], unit action [B, 3], log_prob [B], value [B])."""
        mean, log_std = pi.apply(params["policy"], normalize(params["obs_norm"], obs))
        a = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        cmd = unit_to_command(jnp.clip(a, -1.0, 1.0))
        return cmd, a, gaussian_log_prob(mean, log_std, a), value(params, critic_obs)

    def loss_fn(trainable, obs_norm, mb):
        mean, log_std = pi.apply(trainable["policy"], normalize(obs_norm, mb["obs"]))
        logp = gaussian_log_prob(mean, log_std, mb["action"])
        v = vf.apply(trainable["value"], mb["critic_obs"])
        ent = jnp.broadcast_to(gaussian_entropy(log_std), logp.shape)
        return ppo_loss(logp, mb["log_prob"], mb["advantage"], v, mb["value"], mb["target"], ent,
                        clip_eps=config.clip_eps, value_coef=config.value_coef,
                        entropy_coef=config.entropy_coef,
                        normalize_advantages=config.normalize_advantages)

    def update(state: PPOState, rollout: Rollout, last_value: jax.Array, key: jax.Array):
        """GAE over the rollout, then update_epochs passes of num_minibatches clipped-PPO steps."""
        # 1. advantages and value targets
        adv, target = gae(rollout.reward, rollout.value, rollout.done, last_value,
                          config.discount, config.gae_lambda)
        flat = {"obs": rollout.obs, "critic_obs": rollout.critic_obs, "action": rollout.action,
                "log_prob": rollout.log_prob, "value": rollout.value, "advantage": adv, "target": target}
        n = rollout.reward.size
        flat = {k: v.reshape(n, *v.shape[2:]) for k, v in flat.items()}
        mb_size = n // config.num_minibatches

        def minibatch_step(carry, mb):
            trainable, opt_state = carry
            (loss, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(trainable, state.params["obs_norm"], mb)
            upd, opt_state = optimizer.update(grads, opt_state, trainable)
            trainable = jax.tree_util.tree_map(lambda p, u: p + u, trainable, upd)
            return (trainable, opt_state), {"loss": loss, **m}

        def epoch(carry, k):
            # 2. shuffle, split into minibatches, one gradient step per minibatch
            perm = jax.random.permutation(k, n)
            mbs = {kk: v[perm].reshape(config.num_minibatches, mb_size, *v.shape[1:]) for kk, v in flat.items()}
            return jax.lax.scan(minibatch_step, carry, mbs)

        trainable = {"policy": state.params["policy"], "value": state.params["value"]}
        (trainable, opt_state), metrics = jax.lax.scan(
            epoch, (trainable, state.opt_state), jax.random.split(key, config.update_epochs))
        new = state.replace(params={**state.params, **trainable}, opt_state=opt_state,
                            step=state.step + config.update_epochs * config.num_minibatches)
        return new, jax.tree_util.tree_map(jnp.mean, metrics)

    return PPOLearner(config=config, init=init, act=act, value=value, update=update,
                      policy_fn=make_policy_fn(config.policy))

"""IQL: implicit Q-learning on the expert data (Kostrikov et al. 2022; paper §3.5, appendix B).

Per update, on one minibatch (the order of the reference implementation):

1. value:  L_V = E[L²_τ(min_i Q̄_i(s, a) − V(s))], expectile τ = 0.7, Q̄ the target critics;
2. actor:  L_π = −E[w log π(a|s)], w = min(exp(β clip(A, 0, 5)), 20), A = min_i Q̄_i(s, a) − V(s), β = 3;
3. critics: L_Q = Σ_i E[(Q_i(s, a) − r − γ (1 − done) V(s'))²], γ = 0.99 (double Q);
4. targets: Q̄ ← 0.005 Q + 0.995 Q̄.

Networks: critics 2 × MLP (256, 256, 256), value MLP (256, 256, 256), actor MLP (256, 256) with a
Gaussian head (tanh mean in the unit command box, state-independent log-std); ReLU; Adam lr 3e-4
with 1000 warmup steps and cosine decay; batch 256. ``encoder="attention"`` in the three specs gives
each network the LiDAR-attention extractor (same architecture, separate parameters). A card's
``network.encoder`` (built-in or plugin, ``nets.PLUGIN_ENCODERS``) is the actor's alone: the critics
and the value keep the paper's MLP on the observation, so an encoder design changes what the policy
perceives and nothing of how its advantages are estimated; the actor's encoder params sit in its
network params, which the policy checkpoint saves (:func:`with_actor_encoder`).

Reward: ``data["reward"]`` [N] if present, else computed from ``goal_dist``, ``next_goal_dist``,
``waypoint_dist`` [N] (metres) as sparse 10·1(d' ≤ 0.51) + dense 0.5 (d − d') + path 5 exp(−d_wp).
Dataset keys: ``obs`` [N, 75], ``action`` [N, 3], ``next_obs`` [N, 75], ``done`` [N], plus the reward.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from navlab.sim.losses import (awr_actor_loss, awr_weights, double_q_loss, expectile_loss,
                           iql_reward_terms, soft_update, td_target)
from navlab.sim.nets import (GOAL_DIST_SCALE_M, OBS_DIM, NetworkSpec, clip_command, command_to_unit, gaussian_log_prob,
                         make_network, normalize, normalizer_fit, normalizer_identity, unit_to_command)
from navlab.sim.train.common import (LoopConfig, Trainer, make_evaluate, make_optimizer, make_pure_train,
                                     pytree_dataclass, scan_updates, to_device, train_eval_split, validate_dataset)
from navlab.sim.errors import ConfigError, DatasetError

KIND = "iql"
REWARD_TERMS = ("goal_dist", "next_goal_dist", "waypoint_dist")


@dataclasses.dataclass(frozen=True)
class IQLNetworks:
    """The three network specs of IQL (paper appendix B, table "IQL")."""

    actor: NetworkSpec = NetworkSpec(hidden=(256, 256), activation="relu", head="gaussian")
    critic: NetworkSpec = NetworkSpec(hidden=(256, 256, 256), activation="relu", head="scalar",
                                      action_input=True)
    value: NetworkSpec = NetworkSpec(hidden=(256, 256, 256), activation="relu", head="scalar")


@dataclasses.dataclass(frozen=True)
class IQLConfig:
    """IQL hyperparameters (defaults: paper appendix B)."""

    networks: IQLNetworks = IQLNetworks()
    learning_rate: float = 3e-4
    warmup_steps: int = 1_000
    min_lr_ratio: float = 0.0
    grad_clip: float | None = None
    batch_size: int = 256
    expectile: float = 0.7
    beta: float = 3.0
    discount: float = 0.99
    target_update_rate: float = 0.005
    awr_clip: tuple[float, float] = (0.0, 5.0)
    awr_max_weight: float = 20.0
    goal_radius: float = 0.51
    sparse_bonus: float = 10.0
    dense_scale: float = 0.5
    path_scale: float = 5.0
    loop: LoopConfig = LoopConfig(total_steps=600_000, steps_per_chunk=1_000, patience=20)
    val_fraction: float = 0.0
    eval_max_rows: int = 65_536
    eval_batch: int = 8_192
    normalize_obs: bool = True

    def validate(self) -> "IQLConfig":
        """Raise :class:`ConfigError` on an out-of-range value; return self."""
        self.loop.validate()
        if not 0.0 < self.expectile < 1.0:
            raise ConfigError(f"expectile {self.expectile!r} must be in (0, 1); the paper uses 0.7")
        if not 0.0 <= self.discount < 1.0:
            raise ConfigError(f"discount {self.discount!r} must be in [0, 1); the paper uses 0.99")
        if not 0.0 < self.target_update_rate <= 1.0:
            raise ConfigError(f"target_update_rate {self.target_update_rate!r} must be in (0, 1]")
        if self.beta < 0:
            raise ConfigError(f"beta {self.beta!r} must be ≥ 0; the paper uses 3.0")
        if not self.awr_clip[0] <= self.awr_clip[1]:
            raise ConfigError(f"awr_clip {self.awr_clip!r} must be (low, high) with low ≤ high")
        if self.awr_max_weight <= 0:
            raise ConfigError(f"awr_max_weight {self.awr_max_weight!r} must be positive")
        if not 0.0 <= self.val_fraction < 0.5:
            raise ConfigError(f"val_fraction {self.val_fraction!r} must be in [0, 0.5)")
        n = self.networks
        if (n.actor.head, n.critic.head, n.value.head) != ("gaussian", "scalar", "scalar") \
                or not n.critic.action_input or n.value.action_input or n.actor.action_input:
            raise ConfigError("IQL needs actor head 'gaussian', critic head 'scalar' with action_input=True, "
                              "value head 'scalar' without action input")
        return self


def default_config() -> IQLConfig:
    """The paper's IQL configuration (a fresh frozen object; derive with dataclasses.replace)."""
    return IQLConfig()


def with_actor_encoder(config: IQLConfig, encoder: str) -> IQLConfig:
    """``config`` whose actor reads observations through ``encoder``; critics and value keep theirs."""
    nets = config.networks
    return dataclasses.replace(config, networks=dataclasses.replace(
        nets, actor=dataclasses.replace(nets.actor, encoder=encoder)))


@pytree_dataclass
class IQLState:
    """Loop carry of IQL.

    actor / value: network params; critics / target_critics: two critics stacked on a leading
    axis of 2; *_opt: optax states; obs_norm: {"mean" [75], "std" [75]}; step: int32 [].
    """

    actor: Any
    critics: Any
    target_critics: Any
    value: Any
    actor_opt: Any
    critic_opt: Any
    value_opt: Any
    obs_norm: Any
    step: jax.Array


def compute_reward(data, config: IQLConfig = IQLConfig()) -> jax.Array:
    """Reward [N]: ``data["reward"]`` if given, else the appendix-B terms summed (see module doc)."""
    if "reward" in data:
        return jnp.asarray(data["reward"], jnp.float32)
    missing = [k for k in REWARD_TERMS if k not in data]
    if missing:
        raise DatasetError(f"IQL dataset has no 'reward' and lacks reward term(s) {missing}; give "
                           f"'reward' [N] or all of {list(REWARD_TERMS)} [N] in metres")
    terms = iql_reward_terms(*(jnp.asarray(data[k], jnp.float32) for k in REWARD_TERMS),
                             goal_radius=config.goal_radius, sparse_bonus=config.sparse_bonus,
                             dense_scale=config.dense_scale, path_scale=config.path_scale)
    return sum(terms.values())


def from_expert_dataset(data) -> dict:
    """IQL's arrays from a navlab expert dataset (:func:`navlab.sim.datasets.load_dataset`): the executed
    command as the action (it caused ``next_obs``), and the reward terms in metres - goal distance
    from obs[0], distance to the nearest of the expert's future waypoints."""
    import numpy as np

    return {"obs": data["obs"], "action": data.get("executed", data["action"]), "next_obs": data["next_obs"],
            "done": data["done"], "goal_dist": data["obs"][:, 0] * GOAL_DIST_SCALE_M,
            "next_goal_dist": data["next_obs"][:, 0] * GOAL_DIST_SCALE_M,
            "waypoint_dist": np.linalg.norm(data["waypoints"], axis=-1).min(axis=-1)}


def make_policy_fn(spec: NetworkSpec = IQLNetworks().actor):
    """policy_fn(params, obs [B, 75]) -> command [B, 3], the actor's mean; params {"net", "obs_norm"}."""
    actor = make_network(spec)

    def policy_fn(params, obs):
        mean, _ = actor.apply(params["net"], normalize(params["obs_norm"], obs))
        return clip_command(unit_to_command(mean))

    return policy_fn


def make_trainer(config: IQLConfig, data) -> Trainer:
    """A :class:`Trainer` for IQL on ``data`` (see the module docstring for the keys)."""
    config.validate()
    required = {"obs": (OBS_DIM,), "action": (3,), "next_obs": (OBS_DIM,), "done": ()}
    if "reward" in data:
        required["reward"] = ()
    else:
        required.update({k: () for k in REWARD_TERMS if k in data})
    validate_dataset(data, required, name="IQL dataset")
    arrays = to_device(data, ["obs", "action", "next_obs", "done"])
    arrays["reward"] = compute_reward(data, config)
    train_data, val_data = train_eval_split(arrays, config)
    nets = config.networks
    actor, critic, value = make_network(nets.actor), make_network(nets.critic), make_network(nets.value)
    opt_args = (config.learning_rate, config.warmup_steps, config.loop.total_steps,
                config.min_lr_ratio, config.grad_clip)
    actor_opt, critic_opt, value_opt = (make_optimizer(*opt_args) for _ in range(3))
    obs_norm = normalizer_fit(train_data["obs"]) if config.normalize_obs else normalizer_identity()

    def q_both(critics, obs_n, action):
        return jax.vmap(lambda p: critic.apply(p, obs_n, action))(critics)  # [2, B]

    def init(key: jax.Array) -> IQLState:
        k_a, k_q, k_v = jax.random.split(key, 3)
        a_params = actor.init(k_a)
        q_params = jax.vmap(critic.init)(jax.random.split(k_q, 2))
        v_params = value.init(k_v)
        return IQLState(actor=a_params, critics=q_params, target_critics=q_params, value=v_params,
                        actor_opt=actor_opt.init(a_params), critic_opt=critic_opt.init(q_params),
                        value_opt=value_opt.init(v_params), obs_norm=obs_norm,
                        step=jnp.zeros((), jnp.int32))

    def losses(state: IQLState, batch: dict):
        """The three losses' pieces, for evaluation."""
        obs_n = normalize(state.obs_norm, batch["obs"])
        next_n = normalize(state.obs_norm, batch["next_obs"])
        q_t = jnp.min(q_both(state.target_critics, obs_n, batch["action"]), axis=0)
        v = value.apply(state.value, obs_n)
        y = td_target(batch["reward"], batch["done"], value.apply(state.value, next_n), config.discount)
        q = q_both(state.critics, obs_n, batch["action"])
        return q_t - v, q - y[None]

    def update(state: IQLState, batch: dict):
        obs_n = normalize(state.obs_norm, batch["obs"])
        next_n = normalize(state.obs_norm, batch["next_obs"])
        act_u = jnp.clip(command_to_unit(batch["action"]), -1.0 + 1e-4, 1.0 - 1e-4)
        q_target = jnp.min(q_both(state.target_critics, obs_n, batch["action"]), axis=0)

        # 1. value: expectile regression towards the target critics' min
        def v_loss_fn(vp):
            return expectile_loss(q_target - value.apply(vp, obs_n), config.expectile)

        v_loss, v_grads = jax.value_and_grad(v_loss_fn)(state.value)
        v_upd, value_opt_state = value_opt.update(v_grads, state.value_opt, state.value)
        v_params = optax_apply(state.value, v_upd)

        # 2. actor: advantage-weighted regression with the updated value
        adv = q_target - value.apply(v_params, obs_n)
        weights = awr_weights(adv, config.beta, config.awr_clip, config.awr_max_weight)

        def a_loss_fn(ap):
            mean, log_std = actor.apply(ap, obs_n)
            return awr_actor_loss(gaussian_log_prob(mean, log_std, act_u), weights)

        a_loss, a_grads = jax.value_and_grad(a_loss_fn)(state.actor)
        a_upd, actor_opt_state = actor_opt.update(a_grads, state.actor_opt, state.actor)
        a_params = optax_apply(state.actor, a_upd)

        # 3. critics: TD towards r + γ (1 − done) V(s') with the updated value
        y = td_target(batch["reward"], batch["done"], value.apply(v_params, next_n), config.discount)

        def q_loss_fn(qp):
            q = q_both(qp, obs_n, batch["action"])
            return double_q_loss(q[0], q[1], y), q

        (q_loss, q), q_grads = jax.value_and_grad(q_loss_fn, has_aux=True)(state.critics)
        q_upd, critic_opt_state = critic_opt.update(q_grads, state.critic_opt, state.critics)
        q_params = optax_apply(state.critics, q_upd)

        # 4. Polyak update of the target critics
        q_target_params = soft_update(state.target_critics, q_params, config.target_update_rate)
        new = state.replace(actor=a_params, critics=q_params, target_critics=q_target_params,
                            value=v_params, actor_opt=actor_opt_state, critic_opt=critic_opt_state,
                            value_opt=value_opt_state, step=state.step + 1)
        metrics = {"loss": v_loss + q_loss + a_loss, "value_loss": v_loss, "critic_loss": q_loss,
                   "actor_loss": a_loss, "advantage": jnp.mean(adv), "awr_weight": jnp.mean(weights),
                   "q": jnp.mean(q)}
        return new, metrics

    steps = config.loop.steps_per_chunk

    @jax.jit
    def train_chunk(state, key, d):
        return scan_updates(update, state, d, key, steps, config.batch_size, config.loop.scan_unroll)

    # held-out TD error of the critics (mean of both), the criterion for early stopping
    evaluate = make_evaluate(lambda state, rows: jnp.mean(jnp.square(losses(state, rows)[1]), axis=0),
                             val_data, config.eval_batch)

    spec = {"actor": nets.actor, "critic": nets.critic, "value": nets.value}
    return Trainer(kind=KIND, config=config, network=spec, loop=config.loop,
                   samples_per_step=config.batch_size, init=init, train_chunk=train_chunk,
                   data=train_data, evaluate=evaluate, eval_data=val_data,
                   policy_params=lambda s: {"net": s.actor, "obs_norm": s.obs_norm},
                   policy_fn=make_policy_fn(nets.actor))


def optax_apply(params, updates):
    """params + updates, leaf by leaf (optax.apply_updates without the dtype casts)."""
    return jax.tree_util.tree_map(lambda p, u: p + u, params, updates)


def make_train(config: IQLConfig, data):
    """PureJaxRL-style ``train(key) -> (IQLState, metrics)``: the whole run in one jitted call."""
    return make_pure_train(make_trainer(config, data))

"""PPO on the navigation environment: actor-critic, reward terms, the update, the online trainer.

:func:`make_trainer` returns a ``Trainer`` whose jitted ``train_chunk`` scans
``updates_per_chunk`` iterations, each

    reset pool: ``reset_pool`` fresh episodes (all B by default; B/16 for the privileged env,
                whose reset runs the planner) that finished environments continue with;
    rollout:    lax.scan over ``unroll_length`` steps of ``act`` + vmapped ``env.step`` on
                ``num_envs`` environments -> :class:`Rollout` [T, B] (reward = Σ named terms ×
                scales, times ``reward_scaling`` for the learner; timeouts are treated as terminal);
    update:     :func:`PPOLearner.update` (GAE, then ``update_epochs`` × ``num_minibatches``
                clipped PPO steps) -> new state, metrics

and plugs into :func:`navlab.sim.train.common.fit` (one fit "step" = one iteration, ``samples_per_step``
= T · B env steps; ``total_steps`` counts env steps). Saved policy params: {"net", "obs_norm"}.

Policy: MLP (512, 256, 128) Swish, Gaussian in the unit command box (tanh mean, state-independent
log-std); the sampled unit action is clipped to [-1, 1] and rescaled to the command ranges.
Value: MLP (512, 256, 128). Privileged critic (``default_config(privileged=True)``): the value
network also reads the planner's 10 body-frame waypoints (20 values / 5 m) and the
waypoint-progress term (displacement along the planned path, m) is on.
Plugins: critic-only features (``critic_features``, :data:`PLUGIN_CRITIC_FEATURES`) are appended to
the value network's input, never the actor's; auxiliary losses (``auxiliary``, navlab.sim.auxiliary)
are added to the loss on the actor's encoder features / core. Neither is in the saved policy, so a
checkpoint loads and evaluates with no plugin present.
Defaults: paper appendix B (lr 3e-4, ε 0.15, entropy 0.003, γ 0.997, λ 0.97, 512 envs, unroll 25,
8 updates per batch). Ours: reward_scaling 0.01 (values O(10) so one global-norm clip serves both
networks), no value clipping, waypoint-progress scale 50, stuck = moved < 0.1 m/s · dt.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from navlab.sim import auxiliary
from navlab.sim.env import COLLISION, FALL, RUNNING, SUCCESS, NavEnv, to_body_frame
from navlab.sim.losses import gae, ppo_loss
from navlab.sim.nets import (OBS_DIM, NetworkSpec, clip_command, gaussian_entropy, gaussian_log_prob,
                         make_network, normalize, normalizer_identity, unit_to_command)
from navlab.sim.train.common import (LoopConfig, Trainer, make_optimizer, make_pure_train, minibatch_epochs,
                                 pytree_dataclass)
from navlab.sim.errors import ConfigError

KIND = "ppo"
TRAINABLE = ("policy", "value", "aux")  # learner params the optimiser updates ("aux" only with auxiliaries)
N_WAYPOINTS = 10  # planner waypoints the privileged critic reads (every 2nd of 20 path cells)
WAYPOINT_SCALE_M = 5.0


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
    clip_value: bool = False
    rewards: PPORewardScales = PPORewardScales()
    privileged: bool = False
    total_steps: int = 500_000_000
    updates_per_chunk: int = 10
    checkpoint_every_chunks: int = 10
    reward_scaling: float = 0.01
    reset_pool: int | None = None
    density: float = 0.04
    stuck_speed: float = 0.1
    #: plugin reward terms (name, scale), functions in :data:`PLUGIN_REWARD_TERMS`; logged as reward/<name>
    plugin_rewards: tuple[tuple[str, float], ...] = ()
    #: plugin critic-only features, in order, functions in :data:`PLUGIN_CRITIC_FEATURES` (value input only)
    critic_features: tuple[str, ...] = ()
    #: plugin auxiliary losses on the actor (navlab.sim.auxiliary.PLUGIN_AUXILIARY); logged as aux/<name>
    auxiliary: tuple[auxiliary.AuxTerm, ...] = ()

    @property
    def steps_per_iteration(self) -> int:
        """Environment steps per iteration (one rollout + one update): num_envs · unroll_length."""
        return self.num_envs * self.unroll_length

    @property
    def iterations(self) -> int:
        """Iterations of a full run: total_steps env steps rounded up to whole rollouts."""
        return -(-self.total_steps // self.steps_per_iteration)

    @property
    def loop(self) -> LoopConfig:
        """The host loop in iterations (``fit`` counts one rollout + update as one step)."""
        return LoopConfig(total_steps=self.iterations, steps_per_chunk=min(self.updates_per_chunk, self.iterations),
                          patience=1, checkpoint_every_chunks=self.checkpoint_every_chunks)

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
        if self.privileged and self.critic_extra_dim != 2 * N_WAYPOINTS:
            raise ConfigError(f"the privileged critic reads {N_WAYPOINTS} planner waypoints, so critic_extra_dim "
                              f"must be {2 * N_WAYPOINTS}, got {self.critic_extra_dim!r}")
        if self.total_steps < 1 or self.updates_per_chunk < 1 or self.checkpoint_every_chunks < 1:
            raise ConfigError(f"total_steps {self.total_steps!r}, updates_per_chunk {self.updates_per_chunk!r} and "
                              f"checkpoint_every_chunks {self.checkpoint_every_chunks!r} must be ≥ 1")
        if not self.reward_scaling > 0:
            raise ConfigError(f"reward_scaling {self.reward_scaling!r} must be positive (0.01 keeps values O(10))")
        if self.reset_pool is not None and not 1 <= self.reset_pool <= self.num_envs:
            raise ConfigError(f"reset_pool {self.reset_pool!r} must be None or in [1, num_envs={self.num_envs}]")
        if self.density != 0.04:
            raise ConfigError(f"density {self.density!r}: PPO trains at the pinned density 0.04 only")
        missing = sorted(n for n, _ in self.plugin_rewards if n not in PLUGIN_REWARD_TERMS)
        if missing:
            raise ConfigError(f"plugin reward terms {missing} are not registered in this process (registered: "
                              f"{sorted(PLUGIN_REWARD_TERMS) or 'none'}); the lab installs a workspace's plugins first")
        return self

    def check_plugins(self) -> None:
        """Critic features and auxiliary modules are registered in this process (needed to train, not to
        load or evaluate the policy, which holds neither)."""
        missing = sorted(n for n in self.critic_features if n not in PLUGIN_CRITIC_FEATURES)
        if missing:
            raise ConfigError(f"critic features {missing} are not registered in this process (registered: "
                              f"{sorted(PLUGIN_CRITIC_FEATURES) or 'none'}); the lab installs a workspace's "
                              "plugins first")
        if len(set(self.critic_features)) != len(self.critic_features):
            raise ConfigError(f"critic features {list(self.critic_features)} name one feature twice; list each once")
        auxiliary.check(tuple(self.auxiliary))


def default_config(privileged: bool = False) -> PPOConfig:
    """The paper's PPO configuration (a fresh frozen object; derive with dataclasses.replace).

    ``privileged=True``: the ``ppo-privileged`` variant — the critic also reads the planner's
    10 waypoints (20 values) and the waypoint-progress term is on (scale 50 per metre, ours).
    """
    if privileged:
        return PPOConfig(privileged=True, critic_extra_dim=2 * N_WAYPOINTS,
                         rewards=PPORewardScales(waypoint_progress=50.0))
    return PPOConfig()


#: Plugin reward terms of this process: name -> term(step) -> [B], a pure JAX function of the step's
#: quantities (keys: navlab.sim.step_quantities.STEP_QUANTITIES, filled in transition_reward_terms).
#: The lab fills this mapping in the job process (navlab.lab.trainers.install_plugins).
PLUGIN_REWARD_TERMS: dict[str, Callable[[dict], jax.Array]] = {}


#: Plugin critic-only features of this process: name -> feature(q) -> [B, k], a pure JAX function of the
#: critic's quantities (keys: navlab.sim.step_quantities.CRITIC_QUANTITIES, built in critic_quantities),
#: its parameters already bound by the lab (navlab.lab.trainers.install_plugins calls factory(**params)).
PLUGIN_CRITIC_FEATURES: dict[str, Callable[[dict], jax.Array]] = {}


def critic_quantities(env: NavEnv, s: Any, waypoints: jax.Array | None) -> dict[str, jax.Array]:
    """What a critic feature sees of a batched env state [B] (CRITIC_QUANTITIES), all float32.

    Computed from the true map (the privileged information a critic may use and an actor may not):
    trees in the body frame, and the clearance from the robot's edge to the nearest trunk or wall.
    """
    c = env.config
    pose, mask = jax.vmap(env.body.pose)(s.body), s.episode.forest.mask.astype(jnp.float32)
    trees = jax.vmap(to_body_frame)(s.episode.forest.trees, pose)                     # [B, M, 2]
    dist = jnp.linalg.norm(trees, axis=-1) - c.tree_radius - c.robot_radius           # [B, M]
    tree_gap = jnp.min(jnp.where(mask > 0, dist, jnp.inf), axis=-1)
    xy = pose[:, :2]
    wall_gap = jnp.minimum(jnp.min(xy, -1), jnp.min(c.room_size - xy, -1)) - c.robot_radius
    nearest = jnp.argmin(jnp.where(mask > 0, dist, jnp.inf), axis=-1)
    q = {"obs": s.obs, "clearance": jnp.minimum(tree_gap, wall_gap), "tree_clearance": tree_gap,
         "wall_clearance": wall_gap, "nearest_tree": jnp.take_along_axis(trees, nearest[:, None, None], 1)[:, 0],
         "trees": trees, "tree_mask": mask, "goal_dist": s.goal_dist}
    if waypoints is not None:
        q["waypoints"] = waypoints
    return {k: jnp.asarray(v, jnp.float32) for k, v in q.items()}


def critic_feature_values(q: dict[str, jax.Array], names: tuple[str, ...]) -> jax.Array:
    """The configured critic features of quantities ``q``, concatenated -> [B, Σk] (a wrong shape or a
    quantity this paradigm lacks is a ConfigError naming the feature)."""
    out = []
    for name in names:
        try:
            v = jnp.asarray(PLUGIN_CRITIC_FEATURES[name](q), jnp.float32)
        except KeyError as exc:
            raise ConfigError(f"critic feature {name!r} read quantity {exc} which this trainer does not give "
                              f"(it gives {sorted(q)}; 'waypoints' only under ppo-privileged)") from None
        if v.ndim != 2 or v.shape[0] != q["obs"].shape[0]:
            raise ConfigError(f"critic feature {name!r} returned {tuple(v.shape)} for {q['obs'].shape[0]} envs; "
                              f"expected [B, k] (one row of k ≥ 1 values per env)")
        out.append(v)
    return jnp.concatenate(out, -1)


def plugin_reward_terms(step: dict, plugin_rewards: tuple[tuple[str, float], ...]) -> dict[str, jax.Array]:
    """Scaled plugin terms {name: scale · term(step)} [B] (the term's sign is its own)."""
    return {name: scale * jnp.asarray(PLUGIN_REWARD_TERMS[name](step), jnp.float32)
            for name, scale in plugin_rewards}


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
    """Loop carry of PPO: params {"policy", "value", "obs_norm"} (+ "aux" with auxiliary modules); optax
    state; updates done."""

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
    """Deterministic policy_fn(params, obs [..., 75]) -> command [..., 3] (the Gaussian's mean).

    params: the saved-policy format of every trainer, {"net": actor params, "obs_norm": {...}}
    (:func:`export_policy_params` of a PPO state's params).
    """
    net = make_network(spec)

    def policy_fn(params, obs):
        mean, _ = net.apply(params["net"], normalize(params["obs_norm"], obs))
        return clip_command(unit_to_command(mean))

    return policy_fn


def export_policy_params(params: Any) -> dict:
    """Learner params {"policy", "value", "obs_norm"} -> saved-policy params {"net", "obs_norm"}."""
    return {"net": params["policy"], "obs_norm": params["obs_norm"]}


def make_learner(config: PPOConfig, critic_feature_dim: int = 0) -> PPOLearner:
    """Build PPO's init / act / update for ``config`` (validated); the critic reads 75 +
    ``critic_extra_dim`` + ``critic_feature_dim`` values (the last: the plugin critic features)."""
    config.validate()
    aux_terms = tuple(config.auxiliary)
    auxiliary.check(aux_terms)
    value_spec = dataclasses.replace(config.value, obs_dim=OBS_DIM + config.critic_extra_dim + critic_feature_dim)
    pi, vf = make_network(config.policy), make_network(value_spec)
    optimizer = make_optimizer(config.learning_rate, config.warmup_steps, config.total_updates,
                               config.min_lr_ratio, config.grad_clip)

    def init(key: jax.Array) -> PPOState:
        k_pi, k_v = jax.random.split(key)
        params = {"policy": pi.init(k_pi), "value": vf.init(k_v), "obs_norm": normalizer_identity()}
        if aux_terms:  # only then, from a key of its own: the actor and critic init as without auxiliaries
            k_aux = jax.random.fold_in(key, 1)
            probe = jax.eval_shape(lambda p: pi.apply_aux(p, jnp.zeros((1, OBS_DIM)))[1], params["policy"])
            dims = {"features": probe["features"].shape[-1], "core": probe["core"].shape[-1], "obs": OBS_DIM}
            params["aux"] = auxiliary.init(aux_terms, k_aux, dims)
        trainable = {k: params[k] for k in TRAINABLE if k in params}
        return PPOState(params=params, opt_state=optimizer.init(trainable), step=jnp.zeros((), jnp.int32))

    def value(params, critic_obs):
        return vf.apply(params["value"], critic_obs)

    def act(params, obs: jax.Array, critic_obs: jax.Array, key: jax.Array):
        """Sample: returns (command [B, 3], unit action [B, 3], log_prob [B], value [B])."""
        mean, log_std = pi.apply(params["policy"], normalize(params["obs_norm"], obs))
        a = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        cmd = unit_to_command(jnp.clip(a, -1.0, 1.0))
        return cmd, a, gaussian_log_prob(mean, log_std, a), value(params, critic_obs)

    def loss_fn(trainable, obs_norm, mb, key):
        obs = normalize(obs_norm, mb["obs"])
        mean, log_std = pi.apply(trainable["policy"], obs)
        logp = gaussian_log_prob(mean, log_std, mb["action"])
        v = vf.apply(trainable["value"], mb["critic_obs"])
        ent = jnp.broadcast_to(gaussian_entropy(log_std), logp.shape)
        loss, metrics = ppo_loss(logp, mb["log_prob"], mb["advantage"], v, mb["value"], mb["target"], ent,
                                 clip_eps=config.clip_eps, value_coef=config.value_coef,
                                 entropy_coef=config.entropy_coef,
                                 normalize_advantages=config.normalize_advantages, clip_value=config.clip_value)
        if not aux_terms:
            return loss, metrics

        def forward(x):  # the actor under its current params: its loss trains the encoder and the core
            aux = pi.apply_aux(trainable["policy"], x)[1]
            return {"features": aux["features"], "core": aux["core"]}

        batch = {"obs": obs, "action": mb["action"], "advantage": mb["advantage"], "target": mb["target"]}
        aux_loss, logs = auxiliary.total_loss(aux_terms, trainable["aux"], batch, forward, key)
        return loss + aux_loss, {**metrics, **logs, "aux/total": aux_loss}

    def update(state: PPOState, rollout: Rollout, last_value: jax.Array, key: jax.Array):
        """GAE over the rollout, then update_epochs passes of num_minibatches clipped-PPO steps."""
        # 1. advantages and value targets
        adv, target = gae(rollout.reward, rollout.value, rollout.done, last_value,
                          config.discount, config.gae_lambda)
        flat = {"obs": rollout.obs, "critic_obs": rollout.critic_obs, "action": rollout.action,
                "log_prob": rollout.log_prob, "value": rollout.value, "advantage": adv, "target": target}
        n = rollout.reward.size
        flat = {k: v.reshape(n, *v.shape[2:]) for k, v in flat.items()}
        # 2. update_epochs passes of shuffled minibatches, one gradient step each
        trainable = {k: state.params[k] for k in TRAINABLE if k in state.params}
        if aux_terms:  # per-row seeds: a minibatch step's auxiliary key is its first row's (the control's
            key, k_aux = jax.random.split(key)  # key stream is untouched without auxiliaries)
            flat["aux_seed"] = jax.random.randint(k_aux, (n,), 0, 2**31 - 1, jnp.int32)
        trainable, opt_state, metrics = minibatch_epochs(
            lambda t, mb: loss_fn(t, state.params["obs_norm"], mb,
                                  jax.random.PRNGKey(mb["aux_seed"][0]) if aux_terms else None),
            optimizer, trainable, state.opt_state, flat,
            epochs=config.update_epochs, num_minibatches=config.num_minibatches, key=key)
        new = state.replace(params={**state.params, **trainable}, opt_state=opt_state,
                            step=state.step + config.update_epochs * config.num_minibatches)
        return new, jax.tree_util.tree_map(jnp.mean, metrics)

    exported = make_policy_fn(config.policy)
    return PPOLearner(config=config, init=init, act=act, value=value, update=update,
                      policy_fn=lambda params, obs: exported(export_policy_params(params), obs))


# --------------------------------------------------------------------------- the online trainer


@pytree_dataclass
class PPOTrainState:
    """Loop carry of the online trainer.

    learner: :class:`PPOState`; env: the batched environment ``State`` [B] (episodes continue
    across iterations and chunks); iteration: int32 [] rollouts done.
    """

    learner: PPOState
    env: Any
    iteration: jax.Array


def _beam_angles(n_beams: int) -> jax.Array:
    return 2.0 * jnp.pi * jnp.arange(n_beams, dtype=jnp.float32) / n_beams


def time_to_collision(lidar_m: jax.Array, command: jax.Array, robot_radius: float,
                      horizon_s: float = 10.0) -> jax.Array:
    """Time [s] until the robot disc reaches the nearest LiDAR return at the commanded velocity.

    lidar_m [..., 64] ranges in metres (beam i at 2πi/64); command [..., 3]. Per beam the closing
    speed is vx cos θ_i + vy sin θ_i; beams not being approached count as ``horizon_s``. -> [...].
    """
    ang = _beam_angles(lidar_m.shape[-1])
    closing = command[..., 0:1] * jnp.cos(ang) + command[..., 1:2] * jnp.sin(ang)
    gap = jnp.maximum(lidar_m - robot_radius, 0.0)
    ttc = jnp.where(closing > 1e-3, gap / jnp.maximum(closing, 1e-3), horizon_s)
    return jnp.minimum(jnp.min(ttc, axis=-1), horizon_s)


def transition_reward_terms(env: NavEnv, state: Any, nxt: Any, waypoints: jax.Array | None,
                            config: PPOConfig) -> dict[str, jax.Array]:
    """Scaled PPO reward terms of one batched transition state -> nxt (see :func:`reward_terms`).

    state, nxt: env ``State`` [B]; waypoints: [B, 10, 2] body-frame planner waypoints of ``state``
    (privileged variant) or None. The waypoint progress is the step's displacement projected on the
    direction to the second waypoint (≈ 1 m down the planned path), in metres.
    """
    c = env.config
    cmd, prev_cmd = nxt.cmd_hist[:, 0], state.cmd_hist[:, 0]
    pose0 = jax.vmap(env.body.pose)(state.body)
    pose1 = jax.vmap(env.body.pose)(nxt.body)
    step_len = jnp.linalg.norm(pose1[:, :2] - pose0[:, :2], axis=-1)
    lidar_m = nxt.obs[:, 2:2 + c.n_beams] * c.lidar_range
    wp_progress = None
    if waypoints is not None:
        disp = jax.vmap(to_body_frame)(pose1[:, :2], pose0)  # [B, 2] in the old body frame
        d = waypoints[:, 1]
        wp_progress = jnp.sum(disp * d, -1) / jnp.maximum(jnp.linalg.norm(d, axis=-1), 1e-6)
        wp_progress = jnp.where(jnp.linalg.norm(d, axis=-1) > 1e-6, wp_progress, 0.0)
    ttc = time_to_collision(lidar_m, cmd, c.robot_radius)
    stuck = (step_len < config.stuck_speed * c.ctrl_dt) & ~nxt.done
    terms = reward_terms(
        reached=nxt.outcome == SUCCESS, goal_dist=state.goal_dist, next_goal_dist=nxt.goal_dist,
        collided=nxt.outcome == COLLISION, fell=nxt.outcome == FALL, command=cmd, prev_command=prev_cmd,
        time_to_collision=ttc, stuck=stuck, waypoint_progress=wp_progress, scales=config.rewards)
    if config.plugin_rewards:
        f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        step = {"obs": state.obs, "next_obs": nxt.obs, "command": cmd, "prev_command": prev_cmd,
                "goal_dist": state.goal_dist, "next_goal_dist": nxt.goal_dist, "reached": f(nxt.outcome == SUCCESS),
                "collided": f(nxt.outcome == COLLISION), "fell": f(nxt.outcome == FALL), "time_to_collision": ttc,
                "stuck": f(stuck)}
        terms.update(plugin_reward_terms(step, config.plugin_rewards))
    return terms


def make_trainer(config: PPOConfig, data: Any = None, *, env_config: Any = None) -> Trainer:
    """The online PPO :class:`Trainer`: ``train_chunk`` scans ``updates_per_chunk`` iterations.

    One iteration: reset pool (``reset_pool`` fresh episodes, all ``num_envs`` by default, 1/16 of
    them for the privileged env whose reset runs the planner) -> rollout ``lax.scan`` over
    ``unroll_length`` steps of act + vmapped ``env.step``, finished environments continuing with a
    pool episode -> :func:`PPOLearner.update`. Metrics per iteration: the learner's ("loss",
    "policy_loss", ..., ``aux/<name>`` and ``aux/total`` with auxiliary modules), ``critic_dim`` (the
    value network's input width), ``reward/<term>`` (mean scaled term per env step), ``reward/total``,
    ``episodes`` (finished in the rollout), ``success`` / ``collision`` (fractions of those).
    ``data`` is unused (online); ``env_config`` defaults to navlab's ``default_config()`` at the
    training density 0.04 (its density must be 0.04).
    """
    from navlab.sim.config import default_config as default_env_config
    from navlab.sim.env import make_env

    config.validate()
    config.check_plugins()
    env_config = env_config or default_env_config()
    if env_config.density != config.density:
        raise ConfigError(f"env density {env_config.density!r}: PPO trains at density {config.density} only")
    env = make_env(env_config, privileged=config.privileged)
    loop = config.loop.validate()
    n_grad = config.iterations * config.update_epochs * config.num_minibatches
    B, T = config.num_envs, config.unroll_length
    pool_size = config.reset_pool or (max(1, B // 16) if config.privileged else B)
    reset = jax.vmap(env.reset)

    def critic_input(s) -> tuple[jax.Array, jax.Array | None]:
        """critic obs [B, 75 (+20) (+ plugin features)] and the body-frame waypoints [B, 10, 2] (privileged)."""
        parts, wps = [s.obs], None
        if config.privileged:
            pts = jax.vmap(lambda st: env.privileged_observation(st, 2 * N_WAYPOINTS)["waypoints"])(s)
            wps = pts[:, 2::2]  # [B, 10, 2], every second path cell, ≈ 0.4 m apart
            parts.append(wps.reshape(s.obs.shape[0], -1) / WAYPOINT_SCALE_M)
        if config.critic_features:  # the critic's own inputs: the actor never reads them
            parts.append(critic_feature_values(critic_quantities(env, s, wps), config.critic_features))
        return (parts[0] if len(parts) == 1 else jnp.concatenate(parts, -1)), wps

    feature_dim = 0
    if config.critic_features:  # their width, from one abstract step (no compute)
        probe = jax.eval_shape(lambda k: critic_input(reset(jax.random.split(k, 2)))[0], jax.random.PRNGKey(0))
        feature_dim = probe.shape[-1] - OBS_DIM - config.critic_extra_dim
    learner = make_learner(dataclasses.replace(config, total_updates=max(n_grad, 1)), feature_dim)

    def init(key: jax.Array) -> PPOTrainState:
        k_learner, k_env = jax.random.split(key)
        return PPOTrainState(learner=learner.init(k_learner), env=reset(jax.random.split(k_env, B)),
                             iteration=jnp.zeros((), jnp.int32))

    def merge(done, fresh, nxt):
        def sel(f, n):
            return jnp.where(done.reshape(done.shape + (1,) * (n.ndim - 1)), f, n)
        return jax.tree_util.tree_map(sel, fresh, nxt)

    def iteration(ts: PPOTrainState, key: jax.Array):
        k_pool, k_pick, k_act, k_update = jax.random.split(key, 4)
        del key
        params = ts.learner.params
        # 1. fresh episodes for the environments that finish during this rollout
        pool = reset(jax.random.split(k_pool, pool_size))
        # a full pool is env i's own fresh episode for env i: no picks, no gather (an identity copy per step)
        picks = None if pool_size == B else jax.random.randint(k_pick, (T, B), 0, pool_size)

        # 2. rollout: T steps of act + env.step on B environments, auto-reset from the pool
        def env_step(s, xs):
            k, pick = xs
            critic_obs, wps = critic_input(s)
            cmd, action, log_prob, value = learner.act(params, s.obs, critic_obs, k)
            nxt = jax.vmap(env.step)(s, cmd)
            terms = transition_reward_terms(env, s, nxt, wps, config)
            reward = sum(terms.values())
            # the gather + select touch every env's planner field: only on steps where one finished
            s_next = jax.lax.cond(jnp.any(nxt.done),
                                  lambda: merge(nxt.done, pool if pick is None else
                                                jax.tree_util.tree_map(lambda x: x[pick], pool), nxt),
                                  lambda: nxt)
            step = Rollout(obs=s.obs, critic_obs=critic_obs, action=action, log_prob=log_prob, value=value,
                           reward=reward * config.reward_scaling, done=nxt.done.astype(jnp.float32))
            info = {f"reward/{k}": v for k, v in terms.items()}
            info["reward/total"] = reward
            info["outcome"] = nxt.outcome
            return s_next, (step, info)

        env_state, (rollout, info) = jax.lax.scan(env_step, ts.env, (jax.random.split(k_act, T), picks))
        last_value = learner.value(params, critic_input(env_state)[0])
        # 3. GAE + clipped PPO epochs
        new_learner, metrics = learner.update(ts.learner, rollout, last_value, k_update)
        outcome = info.pop("outcome")
        finished = jnp.sum(outcome != RUNNING)
        per = jnp.maximum(finished, 1)
        metrics = {**metrics, **{k: jnp.mean(v) for k, v in info.items()},
                   "episodes": finished.astype(jnp.float32), "critic_dim": jnp.float32(rollout.critic_obs.shape[-1]),
                   "success": jnp.sum(outcome == SUCCESS) / per, "collision": jnp.sum(outcome == COLLISION) / per}
        return PPOTrainState(learner=new_learner, env=env_state, iteration=ts.iteration + 1), metrics

    k_chunk = loop.steps_per_chunk

    @jax.jit
    def train_chunk(ts: PPOTrainState, key: jax.Array, _data: Any = None):
        return jax.lax.scan(lambda s, i: iteration(s, jax.random.fold_in(key, i)), ts, jnp.arange(k_chunk))

    return Trainer(kind="ppo-privileged" if config.privileged else KIND, config=config, network=config.policy,
                   loop=loop, samples_per_step=config.steps_per_iteration, init=init, train_chunk=train_chunk,
                   data=None, evaluate=None, eval_data=None,
                   policy_params=lambda ts: export_policy_params(ts.learner.params),
                   policy_fn=make_policy_fn(config.policy))


def make_train(config: PPOConfig, env_config: Any = None) -> Callable[[jax.Array], tuple[PPOTrainState, dict]]:
    """PureJaxRL-style ``train(key) -> (PPOTrainState, metrics {name: [chunks, K]})`` in one jit."""
    return make_pure_train(make_trainer(config, env_config=env_config))

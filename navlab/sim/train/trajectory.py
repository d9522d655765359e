"""PIL trajectory: predict the expert's next 10 waypoints, track them with Pure Pursuit.

The network outputs 10 waypoints × (x, y) in the robot frame, 0.5 s apart, as 5 m × tanh;
loss E‖f(o) − τ*‖²; Adam lr 5e-3, 3000 warmup steps, cosine to 1 % (min LR ratio 0.01), batch
1024 (the attention variant: lr 1e-3, batch 512). At inference a pure-JAX Pure Pursuit turns the
waypoints into a command (lookahead index 5, kp 1, ≤ 0.75 m/s forward, ≤ 0.75 rad/s yaw,
forward speed × max(cos θ, MAF), slowdown within 0.5 m of the goal).

Dataset keys: ``obs`` [N, 75], ``waypoints`` [N, 10, 2] (metres, robot frame).

A tracker head (``network.tracker_head``, a plugin of :data:`navlab.sim.nets.PLUGIN_TRACKER_HEADS`) corrects
the tracker's command: command = head(core, obs, tracked), then clipped to the box. Pure Pursuit's vy
is always 0; a head may add a lateral nudge. It learns from the expert's command (dataset key
``action`` [N, 3]): loss = waypoint loss + ‖command − a*‖². Gradients stop at the head's inputs (the
tracked command and the core features are ``stop_gradient``): the command loss trains the head alone,
the waypoint network learns exactly as the same card without a head would (same init, same batches),
so the head is a module after a fixed tracker and the matched control differs by the head only.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from navlab.sim.auxiliary import AuxTerm
from navlab.sim.nets import (GOAL_DIST_SCALE_M, PLUGIN_TRACKER_HEADS, NetworkSpec, clip_command, make_network,
                             normalize)
from navlab.sim.train.common import LoopConfig, Trainer, make_pure_train
from navlab.sim.errors import ConfigError
from navlab.sim.train.supervised import default_loop, make_supervised_trainer

KIND = "trajectory"


@dataclasses.dataclass(frozen=True)
class PurePursuitConfig:
    """Pure Pursuit on predicted waypoints (paper appendix B, "Pure Pursuit Controller")."""

    lookahead_index: int = 5
    kp: float = 1.0
    max_forward: float = 0.75
    max_yaw_rate: float = 0.75
    maf: float = 0.0
    slowdown_distance: float = 0.5

    def validate(self, n_waypoints: int = 10) -> "PurePursuitConfig":
        """Raise :class:`ConfigError` on an out-of-range value; return self."""
        if not 0 <= self.lookahead_index < n_waypoints:
            raise ConfigError(f"lookahead_index {self.lookahead_index!r} must be in [0, {n_waypoints - 1}] "
                              f"(0-based index into the {n_waypoints} predicted waypoints)")
        if self.max_forward < 0 or self.max_yaw_rate < 0 or self.kp < 0:
            raise ConfigError(f"kp {self.kp}, max_forward {self.max_forward} and max_yaw_rate "
                              f"{self.max_yaw_rate} must be non-negative")
        if not 0.0 <= self.maf <= 1.0:
            raise ConfigError(f"maf {self.maf!r} must be in [0, 1]")
        if self.slowdown_distance < 0:
            raise ConfigError(f"slowdown_distance {self.slowdown_distance!r} must be ≥ 0")
        return self


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """PIL-trajectory hyperparameters (defaults: paper appendix B, "PIL Trajectory MLP")."""

    network: NetworkSpec = NetworkSpec(hidden=(512, 256, 128), activation="swish", head="waypoints",
                                       n_waypoints=10, waypoint_scale=5.0)
    learning_rate: float = 5e-3
    warmup_steps: int = 3_000
    min_lr_ratio: float = 0.01
    grad_clip: float | None = None
    batch_size: int = 1_024
    loop: LoopConfig = default_loop()
    val_fraction: float = 0.05
    eval_max_rows: int = 65_536
    eval_batch: int = 8_192
    normalize_obs: bool = True
    pure_pursuit: PurePursuitConfig = PurePursuitConfig()
    auxiliary: tuple[AuxTerm, ...] = ()  # plugin auxiliary losses (navlab.sim.auxiliary), trained beside the policy


def default_config(encoder: str = "mlp") -> TrajectoryConfig:
    """The paper's configuration: ``"mlp"`` (lr 5e-3, batch 1024) or ``"attention"`` (lr 1e-3, batch 512)."""
    if encoder == "attention":
        base = TrajectoryConfig()
        return dataclasses.replace(base, network=dataclasses.replace(base.network, encoder="attention"),
                                   learning_rate=1e-3, batch_size=512)
    if encoder != "mlp":
        raise ConfigError(f"encoder {encoder!r} is unknown; use 'mlp' or 'attention'")
    return TrajectoryConfig()


def pure_pursuit(waypoints: jax.Array, goal_dist: jax.Array, config: PurePursuitConfig) -> jax.Array:
    """Commands [B, 3] that track waypoints [B, W, 2] (robot frame, metres); goal_dist [B] metres.

    θ = atan2(y, x) of the lookahead waypoint; vyaw = clip(kp θ, ±max_yaw_rate);
    vx = max_forward · max(cos θ, MAF) · min(goal_dist / slowdown_distance, 1) (≥ 0); vy = 0.
    """
    target = waypoints[..., config.lookahead_index, :]
    theta = jnp.arctan2(target[..., 1], target[..., 0])
    vyaw = jnp.clip(config.kp * theta, -config.max_yaw_rate, config.max_yaw_rate)
    align = jnp.maximum(jnp.cos(theta), config.maf)
    slow = jnp.minimum(goal_dist / config.slowdown_distance, 1.0) if config.slowdown_distance > 0 else 1.0
    vx = jnp.maximum(config.max_forward * align * slow, 0.0)
    return clip_command(jnp.stack([vx, jnp.zeros_like(vx), vyaw], axis=-1))


def make_forward(spec: NetworkSpec, pp: PurePursuitConfig = PurePursuitConfig()) -> Callable:
    """forward(params, obs [B, 75]) -> (waypoints [B, W, 2], command [B, 3]): the tracked command, corrected by
    the tracker head when the spec has one (unclipped: the loss sees the head's own output)."""
    pp.validate(spec.n_waypoints)
    net = make_network(spec)
    head = PLUGIN_TRACKER_HEADS[spec.tracker_head][1] if spec.tracker_head else None

    def forward(params, obs):
        x = normalize(params["obs_norm"], obs)
        waypoints, aux = net.apply_aux(params["net"], x)
        tracked = pure_pursuit(waypoints, obs[..., 0] * GOAL_DIST_SCALE_M, pp)
        if head is None:
            return waypoints, tracked
        sg = jax.lax.stop_gradient  # the head after a fixed tracker: see the module docstring
        return waypoints, head(params["net"]["tracker"], sg(aux["core"]), x, sg(tracked))

    return forward


def make_policy_fn(spec: NetworkSpec, pp: PurePursuitConfig = PurePursuitConfig()) -> Callable:
    """policy_fn(params, obs [B, 75]) -> command [B, 3]: predicted waypoints tracked by Pure Pursuit (then
    the tracker head, if any), clipped to the command box."""
    forward = make_forward(spec, pp)
    return lambda params, obs: clip_command(forward(params, obs)[1])


def _waypoint_loss(pred, target):
    return jnp.sum(jnp.square(pred - target), axis=(-2, -1))


def make_trainer(config: TrajectoryConfig, data) -> Trainer:
    """A :class:`Trainer` for PIL trajectory on ``data`` ({"obs" [N, 75], "waypoints" [N, W, 2]}, and
    "action" [N, 3] when the network has a tracker head)."""
    spec = config.network
    if spec.head != "waypoints":
        raise ConfigError(f"PIL trajectory needs network.head 'waypoints', got {spec.head!r}")
    if spec.tracker_head:
        if "action" not in data:
            raise ConfigError(f"tracker head {spec.tracker_head!r} learns from the expert's command: the dataset "
                              "needs key 'action' [N, 3] besides 'obs' and 'waypoints'")
        forward = make_forward(spec, config.pure_pursuit)
        return make_supervised_trainer(
            KIND, config, data, target_key="waypoints", target_shape=(spec.n_waypoints, 2), spec=spec,
            extra_targets={"action": (3,)}, predict=forward,
            row_loss=lambda pred, t: _waypoint_loss(pred[0], t["waypoints"])
            + jnp.sum(jnp.square(pred[1] - t["action"]), axis=-1),
            policy_fn=make_policy_fn(spec, config.pure_pursuit))
    return make_supervised_trainer(
        KIND, config, data, target_key="waypoints", target_shape=(spec.n_waypoints, 2), spec=spec,
        row_loss=_waypoint_loss, policy_fn=make_policy_fn(spec, config.pure_pursuit))


def make_train(config: TrajectoryConfig, data):
    """PureJaxRL-style ``train(key) -> (TrainingState, metrics)``: the whole run in one jitted call."""
    return make_pure_train(make_trainer(config, data))

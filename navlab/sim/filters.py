"""Inference-time filters: wrappers around a ``policy_fn(params, obs [..., 75]) -> command [..., 3]``.

A filter is its own class of result (docs/architecture.md §8): it changes what a trained policy emits
without touching its weights, so it is reported beside, not inside, a paradigm's numbers. Each
filter reads only what it declares; the collision-cone filter reads the 64 LiDAR values of the
observation and the emitted command, nothing else.

The names and configs (their fields are the parameters, with ranges) live in the JAX-free
`navlab.sim.filter_configs`, so the lab can check a workspace's filters in its server process.
Registry: ``FILTERS`` maps each of those names to (factory, default config); :func:`load_filter`
builds one from a name and a params dict, with an error naming the valid names or parameters.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from navlab.sim.filter_configs import FILTER_CONFIGS, CollisionConeConfig, filter_config
from navlab.sim.nets import LIDAR_RANGE_M, LIDAR_SLICE, N_BEAMS, clip_command

PolicyFn = Callable[[Any, jax.Array], jax.Array]


def beam_angles() -> jax.Array:
    """Angles [64] of the LiDAR beams, 2πi/64 counter-clockwise from the robot's forward axis."""
    return 2.0 * jnp.pi * jnp.arange(N_BEAMS, dtype=jnp.float32) / N_BEAMS


def stopping_speed(free_dist: jax.Array, config: CollisionConeConfig) -> jax.Array:
    """Largest speed [...] (m/s) that can stop within free_dist [...] (m) under the deceleration cap."""
    a, tr = config.max_decel, config.reaction_time
    d = jnp.maximum(free_dist, 0.0)
    return a * (-tr + jnp.sqrt(tr * tr + 2.0 * d / a))


def cone_free_distance(lidar: jax.Array, heading: jax.Array, config: CollisionConeConfig) -> jax.Array:
    """Free distance [...] (m) along ``heading`` [...] (rad): nearest range in the cone − radius − margin.

    lidar: [..., 64] normalised ranges in [0, 1]; any leading shape, since the evaluation calls a
    policy on one observation [75] (under vmap) as well as on batches [B, 75].
    """
    diff = beam_angles() - heading[..., None]
    ang = jnp.abs(jnp.arctan2(jnp.sin(diff), jnp.cos(diff)))
    ranges = lidar * LIDAR_RANGE_M
    nearest = jnp.min(jnp.where(ang <= config.half_angle, ranges, LIDAR_RANGE_M), axis=-1)
    return nearest - config.robot_radius - config.margin


def collision_cone_filter(obs: jax.Array, command: jax.Array, config: CollisionConeConfig) -> jax.Array:
    """Scale the planar velocity of command [..., 3] so the robot can stop before the cone's obstacle.

    Reads only obs[:, 2:66] (LiDAR) and the command. The planar velocity (vx, vy) is multiplied by
    f = min(1, v_max / ‖(vx, vy)‖) ∈ [0, 1], so its direction is kept and no speed component grows;
    vyaw passes unchanged.
    """
    lidar = obs[..., LIDAR_SLICE]
    vxy = command[..., :2]
    speed = jnp.linalg.norm(vxy, axis=-1)
    heading = jnp.arctan2(command[..., 1], command[..., 0])
    v_max = stopping_speed(cone_free_distance(lidar, heading, config), config)
    factor = jnp.where(speed > v_max, v_max / jnp.maximum(speed, 1e-9), 1.0)
    return clip_command(jnp.concatenate([vxy * factor[..., None], command[..., 2:]], axis=-1))


class PolicyFilter(NamedTuple):
    """A named filter and its config; ``wrap(policy_fn)`` returns the filtered policy_fn."""

    name: str
    config: Any
    apply: Callable[[jax.Array, jax.Array], jax.Array]

    def wrap(self, policy_fn: PolicyFn) -> PolicyFn:
        """filtered(params, obs [..., 75]) = apply(obs, policy_fn(params, obs)) -> [..., 3]."""
        return lambda params, obs: self.apply(obs, policy_fn(params, obs))


def make_collision_cone_filter(config: CollisionConeConfig | None = None) -> PolicyFilter:
    """The collision-cone velocity filter with a deceleration cap (validated config; default if None)."""
    config = (config or CollisionConeConfig()).validate()
    return PolicyFilter("collision-cone", config, lambda obs, cmd: collision_cone_filter(obs, cmd, config))


_FACTORIES: dict[type, Callable[..., PolicyFilter]] = {CollisionConeConfig: make_collision_cone_filter}
# Built from the JAX-free registry, so a name there without a factory here fails at import, not at evaluation.
FILTERS: dict[str, tuple[Callable[..., PolicyFilter], Any]] = {
    name: (_FACTORIES[cls], cls()) for name, cls in FILTER_CONFIGS.items()}


def load_filter(name: str, params: dict[str, Any] | Any = None) -> PolicyFilter:
    """Build the registered filter ``name`` from a params dict (over its defaults) or a config object.

    An unknown name or parameter, or a value out of range, raises ConfigError naming the valid ones.
    """
    given = dataclasses.is_dataclass(params)
    config = filter_config(name, None if given else params)  # also refuses an unknown name
    factory, _ = FILTERS[name]
    return factory(params if given else config)

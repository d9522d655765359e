"""Inference-time filters: wrappers around a ``policy_fn(params, obs [B, 75]) -> command [B, 3]``.

A filter is its own class of result (docs/architecture.md §8): it changes what a trained policy emits
without touching its weights, so it is reported beside, not inside, a paradigm's numbers. Each
filter reads only what it declares; the collision-cone filter reads the 64 LiDAR values of the
observation and the emitted command, nothing else.

Registry: ``FILTERS`` maps a name to (factory, default config); :func:`load_filter` raises an error
listing the valid names for an unknown one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from navlab.sim.nets import LIDAR_RANGE_M, LIDAR_SLICE, N_BEAMS, clip_command
from navlab.sim.errors import ConfigError

PolicyFn = Callable[[Any, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class CollisionConeConfig:
    """Collision-cone velocity filter.

    half_angle: beams within ±half_angle (rad) of the planar velocity's direction form the cone;
    robot_radius + margin (m) is subtracted from the nearest range in the cone to get the free
    distance d; max_decel (m/s², the deceleration cap) and reaction_time (s) set the largest speed
    from which the robot can still stop within d: v_max = a (−t_r + sqrt(t_r² + 2 d / a)).
    """

    half_angle: float = math.radians(30.0)
    robot_radius: float = 0.3
    margin: float = 0.1
    max_decel: float = 1.0
    reaction_time: float = 0.02

    def validate(self) -> "CollisionConeConfig":
        """Raise :class:`ConfigError` on an out-of-range value; return self."""
        if not 0.0 < self.half_angle <= math.pi:
            raise ConfigError(f"half_angle {self.half_angle!r} must be in (0, π] radians")
        if self.max_decel <= 0:
            raise ConfigError(f"max_decel {self.max_decel!r} (the deceleration cap) must be positive, in m/s²")
        if self.robot_radius < 0 or self.margin < 0 or self.reaction_time < 0:
            raise ConfigError(f"robot_radius {self.robot_radius}, margin {self.margin} and reaction_time "
                              f"{self.reaction_time} must be non-negative")
        return self


def beam_angles() -> jax.Array:
    """Angles [64] of the LiDAR beams, 2πi/64 counter-clockwise from the robot's forward axis."""
    return 2.0 * jnp.pi * jnp.arange(N_BEAMS, dtype=jnp.float32) / N_BEAMS


def stopping_speed(free_dist: jax.Array, config: CollisionConeConfig) -> jax.Array:
    """Largest speed [...] (m/s) that can stop within free_dist [...] (m) under the deceleration cap."""
    a, tr = config.max_decel, config.reaction_time
    d = jnp.maximum(free_dist, 0.0)
    return a * (-tr + jnp.sqrt(tr * tr + 2.0 * d / a))


def cone_free_distance(lidar: jax.Array, heading: jax.Array, config: CollisionConeConfig) -> jax.Array:
    """Free distance [B] (m) along ``heading`` [B] (rad): nearest range in the cone − radius − margin.

    lidar: [B, 64] normalised ranges in [0, 1].
    """
    diff = beam_angles()[None, :] - heading[:, None]
    ang = jnp.abs(jnp.arctan2(jnp.sin(diff), jnp.cos(diff)))
    ranges = lidar * LIDAR_RANGE_M
    nearest = jnp.min(jnp.where(ang <= config.half_angle, ranges, LIDAR_RANGE_M), axis=-1)
    return nearest - config.robot_radius - config.margin


def collision_cone_filter(obs: jax.Array, command: jax.Array, config: CollisionConeConfig) -> jax.Array:
    """Scale the planar velocity of command [B, 3] so the robot can stop before the cone's obstacle.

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
        """filtered(params, obs [B, 75]) = apply(obs, policy_fn(params, obs)) -> [B, 3]."""
        return lambda params, obs: self.apply(obs, policy_fn(params, obs))


def make_collision_cone_filter(config: CollisionConeConfig = CollisionConeConfig()) -> PolicyFilter:
    """The collision-cone velocity filter with a deceleration cap (validated config)."""
    config.validate()
    return PolicyFilter("collision_cone", config, lambda obs, cmd: collision_cone_filter(obs, cmd, config))


FILTERS: dict[str, tuple[Callable[..., PolicyFilter], Any]] = {
    "collision_cone": (make_collision_cone_filter, CollisionConeConfig()),
}


def load_filter(name: str, config: Any = None) -> PolicyFilter:
    """Build the registered filter ``name`` (with its default config unless one is given)."""
    if name not in FILTERS:
        raise ConfigError(f"filter {name!r} is unknown; registered filters: {sorted(FILTERS)}")
    factory, default = FILTERS[name]
    return factory(default if config is None else config)

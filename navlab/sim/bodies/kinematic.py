"""``kinematic``: a base that tracks the commanded body-frame velocity with a first-order lag and
acceleration limits, standing in for a frozen locomotion controller.

Dynamics per control step dt (defaults ours, chosen to resemble a trained Go1 joystick policy):
    a = clip((command - v) / tau, -a_max, a_max)        tau = 0.1 s,
    v' = v + a dt                                      a_max = (4 m/s^2, 4 m/s^2, 8 rad/s^2)
    yaw' = yaw + v'_yaw dt;  p' = p + R((yaw + yaw') / 2) v'_xy dt
It never falls.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from navlab.sim.struct import pytree_dataclass


@dataclasses.dataclass(frozen=True)
class KinematicConfig:
    tau: float = 0.1
    accel_max: tuple[float, float, float] = (4.0, 4.0, 8.0)


@pytree_dataclass
class KinematicState:
    """pos [2] world m, yaw [] rad (wrapped to [-pi, pi)), vel [3] body-frame (vx, vy, vyaw)."""

    pos: jax.Array
    yaw: jax.Array
    vel: jax.Array


def wrap_angle(a: jax.Array) -> jax.Array:
    return (a + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


class KinematicBody:
    name = "kinematic"

    def __init__(self, config: KinematicConfig | None = None, dt: float = 0.02):
        self.config = config or KinematicConfig()
        self.dt = dt

    def reset(self, key: jax.Array, pose: jax.Array) -> KinematicState:
        del key
        pose = jnp.asarray(pose, jnp.float32)
        return KinematicState(pos=pose[:2], yaw=pose[2], vel=jnp.zeros(3, jnp.float32))

    def step(self, s: KinematicState, command: jax.Array) -> KinematicState:
        c = self.config
        a_max = jnp.asarray(c.accel_max, jnp.float32)
        acc = jnp.clip((command - s.vel) / c.tau, -a_max, a_max)
        vel = s.vel + acc * self.dt
        yaw_new = s.yaw + vel[2] * self.dt
        mid = s.yaw + 0.5 * vel[2] * self.dt
        cm, sm = jnp.cos(mid), jnp.sin(mid)
        world = jnp.stack([cm * vel[0] - sm * vel[1], sm * vel[0] + cm * vel[1]])
        return KinematicState(pos=s.pos + world * self.dt, yaw=wrap_angle(yaw_new), vel=vel)

    def pose(self, s: KinematicState) -> jax.Array:
        return jnp.concatenate([s.pos, s.yaw[None]])

    def velocity(self, s: KinematicState) -> jax.Array:
        return s.vel

    def fallen(self, s: KinematicState) -> jax.Array:
        return jnp.zeros((), bool)

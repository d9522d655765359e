"""Analytic 2-D LiDAR: ``n_beams`` rays over 360 deg from the robot centre, against cylinders and walls.

Beam ``i`` points at body-frame angle ``2 pi i / n_beams`` (beam 0 straight ahead, counter-clockwise).
A ray p + t d (|d| = 1) meets the circle |x - c| = r at t = b - sqrt(r^2 - e^2) with
b = d . (c - p) and e = d x (c - p) (perpendicular offset; b^2 - |p - c|^2 + r^2 = r^2 - e^2 for
|d| = 1, and the second form keeps f32 accuracy for grazing beams: the first lost up to 2e-4 m at
9 m, failing the 1e-4 m agreement with ``mj_multiRay``), when r^2 - e^2 >= 0 and t > 0; walls at x, y in {0, L} give
t = (bound - p) / d. Ranges are clipped to ``lidar_range`` (max range = nothing hit).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from navlab.sim.config import EnvConfig


def beam_angles(n_beams: int) -> jax.Array:
    """[n_beams] body-frame beam angles in radians."""
    return jnp.arange(n_beams, dtype=jnp.float32) * (2.0 * jnp.pi / n_beams)


def cast(pos: jax.Array, yaw: jax.Array, trees: jax.Array, cfg: EnvConfig) -> jax.Array:
    """pos [2], yaw [], trees [M, 2] -> ranges [n_beams] in metres, in [0, lidar_range]."""
    ang = beam_angles(cfg.n_beams) + yaw
    dx, dy = jnp.cos(ang), jnp.sin(ang)  # [K]
    rx, ry = trees[:, 0] - pos[0], trees[:, 1] - pos[1]  # [M]
    b = dx[:, None] * rx[None, :] + dy[:, None] * ry[None, :]  # [K, M] along the beam
    c = dx[:, None] * ry[None, :] - dy[:, None] * rx[None, :]  # [K, M] across the beam
    disc = cfg.tree_radius**2 - c * c  # = b^2 - |p - c|^2 + r^2, without the f32 cancellation
    t = b - jnp.sqrt(jnp.maximum(disc, 0.0))
    t = jnp.where((disc >= 0.0) & (t > 0.0), t, jnp.inf)
    t_tree = jnp.min(t, axis=-1)
    L = cfg.room_size
    big = jnp.float32(1e9)
    tx = jnp.where(dx > 1e-9, (L - pos[0]) / dx, jnp.where(dx < -1e-9, -pos[0] / dx, big))
    ty = jnp.where(dy > 1e-9, (L - pos[1]) / dy, jnp.where(dy < -1e-9, -pos[1] / dy, big))
    return jnp.minimum(jnp.minimum(t_tree, jnp.minimum(tx, ty)), cfg.lidar_range)

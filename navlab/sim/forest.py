"""The forest: a Poisson point process of cylinders in a walled square room, plus start and goal.

Geometry: the room is [0, L] x [0, L] (L = 30 m) with walls on its four sides. The tree count is
Poisson(density * L^2), centres uniform over the room (trees may touch walls), radius 0.3 m. Arrays
are padded to ``cfg.n_trees_padded`` (static) trees; padded slots sit at ``FAR`` (far outside the
room, so ray casts and collision tests need no mask) and ``mask`` marks the real ones.

Start and goal keep ``cfg.clearance`` between the robot disc and every tree and wall, and are at
least ``cfg.min_start_goal`` apart. Two samplers share this distribution:
- ``sample_forest`` / ``sample_episode`` in JAX (training; jit/vmap-able, density may be traced);
- ``sample_episode_np`` in NumPy (PCG64) for the fixed evaluation set, so it is bit-identical on
  every backend and jax version.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.config import EnvConfig
from navlab.sim.struct import pytree_dataclass

FAR = -1000.0
N_CANDIDATES = 64


@pytree_dataclass
class Forest:
    """trees [M, 2] f32 (padded slots at FAR), mask [M] bool, n [] i32 real trees,
    truncated [] bool (Poisson draw exceeded M and was cut)."""

    trees: jax.Array
    mask: jax.Array
    n: jax.Array
    truncated: jax.Array


@pytree_dataclass
class Episode:
    """A forest with start pose and goal: start [2], start_yaw [], goal [2], valid [] bool
    (False if no start/goal candidate met the clearance rules; such episodes are discarded)."""

    forest: Forest
    start: jax.Array
    start_yaw: jax.Array
    goal: jax.Array
    valid: jax.Array


def sample_forest(key: jax.Array, density: jax.Array | float, cfg: EnvConfig) -> Forest:
    """Sample one padded forest. key: PRNG key; density: [] trees/m^2 (may be traced)."""
    m = cfg.n_trees_padded
    k_count, k_xy = jax.random.split(key)
    lam = jnp.asarray(density, jnp.float32) * cfg.room_size**2
    n_raw = jax.random.poisson(k_count, lam).astype(jnp.int32)
    n = jnp.minimum(n_raw, m)
    xy = jax.random.uniform(k_xy, (m, 2), jnp.float32) * cfg.room_size
    mask = jnp.arange(m) < n
    trees = jnp.where(mask[:, None], xy, FAR)
    return Forest(trees=trees, mask=mask, n=n, truncated=n_raw > m)


def clear_of_trees(points: jax.Array, trees: jax.Array, dist: float) -> jax.Array:
    """points [..., 2], trees [M, 2] -> [...] bool: every tree centre at least ``dist`` away."""
    d2 = jnp.sum((points[..., None, :] - trees) ** 2, axis=-1)
    return jnp.all(d2 >= dist * dist, axis=-1)


def sample_episode(key: jax.Array, density: jax.Array | float, cfg: EnvConfig) -> Episode:
    """Sample forest, start, start yaw and goal (first of 64 candidates meeting the rules)."""
    k_forest, k_start, k_goal, k_yaw = jax.random.split(key, 4)
    forest = sample_forest(k_forest, density, cfg)
    lo = cfg.robot_radius + cfg.clearance
    hi = cfg.room_size - lo
    keep = cfg.tree_radius + cfg.robot_radius + cfg.clearance
    starts = jax.random.uniform(k_start, (N_CANDIDATES, 2), jnp.float32, lo, hi)
    goals = jax.random.uniform(k_goal, (N_CANDIDATES, 2), jnp.float32, lo, hi)
    ok_s = clear_of_trees(starts, forest.trees, keep)
    i_s = jnp.argmax(ok_s)
    start = starts[i_s]
    ok_g = clear_of_trees(goals, forest.trees, keep) & (
        jnp.linalg.norm(goals - start, axis=-1) >= cfg.min_start_goal
    )
    i_g = jnp.argmax(ok_g)
    yaw = jax.random.uniform(k_yaw, (), jnp.float32, -jnp.pi, jnp.pi)
    return Episode(
        forest=forest,
        start=start,
        start_yaw=yaw,
        goal=goals[i_g],
        valid=ok_s[i_s] & ok_g[i_g] & ~forest.truncated,
    )


def sample_episode_np(rng: np.random.Generator, density: float, cfg: EnvConfig) -> dict:
    """NumPy twin of ``sample_episode`` (rejection sampling, float64 then cast to float32).

    Returns a dict of arrays: trees [M, 2] f32, mask [M], n, start [2], start_yaw, goal [2]."""
    m = cfg.n_trees_padded
    while True:
        n = int(rng.poisson(density * cfg.room_size**2))
        if n <= m:
            break
    xy = rng.uniform(0.0, cfg.room_size, size=(n, 2))
    trees = np.full((m, 2), FAR, np.float64)
    trees[:n] = xy
    lo = cfg.robot_radius + cfg.clearance
    hi = cfg.room_size - lo
    keep2 = (cfg.tree_radius + cfg.robot_radius + cfg.clearance) ** 2

    def draw(extra=None):
        for _ in range(10000):
            p = rng.uniform(lo, hi, size=2)
            if n and np.min(np.sum((xy - p) ** 2, axis=1)) < keep2:
                continue
            if extra is not None and np.linalg.norm(p - extra) < cfg.min_start_goal:
                continue
            return p
        raise RuntimeError("no free start/goal after 10000 draws; density far too high")

    start = draw()
    goal = draw(start)
    yaw = rng.uniform(-np.pi, np.pi)
    return {
        "trees": trees.astype(np.float32),
        "mask": np.arange(m) < n,
        "n": np.int32(n),
        "start": start.astype(np.float32),
        "start_yaw": np.float32(yaw),
        "goal": goal.astype(np.float32),
    }


def episode_from_np(d: dict) -> Episode:
    """Wrap (possibly batched) NumPy arrays from ``sample_episode_np`` as an Episode pytree."""
    n = jnp.asarray(d["n"], jnp.int32)
    return Episode(
        forest=Forest(
            trees=jnp.asarray(d["trees"]),
            mask=jnp.asarray(d["mask"]),
            n=n,
            truncated=jnp.zeros_like(n, dtype=bool),
        ),
        start=jnp.asarray(d["start"]),
        start_yaw=jnp.asarray(d["start_yaw"]),
        goal=jnp.asarray(d["goal"]),
        valid=jnp.ones_like(n, dtype=bool),
    )


def collides(pos: jax.Array, trees: jax.Array, cfg: EnvConfig) -> jax.Array:
    """pos [2], trees [M, 2] -> [] bool: the robot disc touches a tree or a wall."""
    r = cfg.robot_radius
    hit_tree = ~clear_of_trees(pos, trees, cfg.tree_radius + r)
    hit_wall = jnp.any(pos < r) | jnp.any(pos > cfg.room_size - r)
    return hit_tree | hit_wall

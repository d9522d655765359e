"""Privileged planner: an optimal wavefront (Dijkstra distance field) on a 0.2 m occupancy grid,
computed in JAX and batched over episodes.

Why a wavefront field and not A*: A* answers one start -> goal query and is a priority-queue loop
that neither jit-compiles well nor batches (each lane pops a different cell). The wavefront is a
min-plus relaxation ``f(c) = min(f(c), f(n) + |c - n| w(c))`` over the 8 neighbours, a handful of
dense array ops per sweep that ``vmap`` turns into one batched program for thousands of episodes on
CPU or GPU. Its fixed point is exactly the Dijkstra cost-to-goal from *every* cell (8-connected,
steps 1 and sqrt 2 cells), so the expert reads the shortest path from wherever the robot is at every
step (a free replan each step, by descending the field) and never loses its plan after a tracking
error. Cost: one field per episode (goal), ~path-length-in-cells sweeps until convergence.

Grid: G x G cells (G = L / resolution = 150); cell (i, j) has centre ((i + .5) res, (j + .5) res),
arrays indexed [i (x), j (y)]. A cell is blocked when its centre is within tree_radius +
robot_radius of a tree centre or within robot_radius of a wall (inflation by the robot radius);
cells within ``margin`` more of a blocked region cost ``margin_weight`` per metre instead of 1.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from navlab.sim.config import EnvConfig, PlannerConfig
from navlab.sim.struct import pytree_dataclass

_NEIGH = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]
_NEIGH_LEN = [math.sqrt(dx * dx + dy * dy) for dx, dy in _NEIGH]


@pytree_dataclass
class Plan:
    """field [G, G] f32: cost-to-goal in metres-equivalent (inf = blocked/unreachable);
    weight [G, G] f32: per-metre cost of leaving each cell (1 or margin_weight; inf if blocked)."""

    field: jax.Array
    weight: jax.Array


def grid_size(cfg: EnvConfig, pcfg: PlannerConfig) -> int:
    return int(round(cfg.room_size / pcfg.resolution))


def to_cell(p: jax.Array, cfg: EnvConfig, pcfg: PlannerConfig) -> jax.Array:
    """p [..., 2] world -> [..., 2] int32 cell index, clipped into the grid."""
    g = grid_size(cfg, pcfg)
    return jnp.clip(jnp.floor(p / pcfg.resolution).astype(jnp.int32), 0, g - 1)


def cell_centre(c: jax.Array, pcfg: PlannerConfig) -> jax.Array:
    return (c.astype(jnp.float32) + 0.5) * pcfg.resolution


def cost_weights(trees: jax.Array, cfg: EnvConfig, pcfg: PlannerConfig) -> jax.Array:
    """trees [M, 2] -> weight [G, G]: inf blocked, margin_weight in the band, else 1.

    Each tree stamps a small window of cells (scatter-min of the centre distance), so the cost is
    O(M * window) rather than O(M * G^2)."""
    g = grid_size(cfg, pcfg)
    res = pcfg.resolution
    r_block = cfg.tree_radius + cfg.robot_radius
    r_band = r_block + pcfg.margin
    h = int(math.ceil(r_band / res)) + 1
    off = jnp.arange(-h, h + 1)
    ox, oy = jnp.meshgrid(off, off, indexing="ij")
    base = jnp.floor(trees / res).astype(jnp.int32)  # [M, 2]
    cx = base[:, 0, None, None] + ox  # [M, W, W]
    cy = base[:, 1, None, None] + oy
    dist = jnp.hypot((cx + 0.5) * res - trees[:, 0, None, None], (cy + 0.5) * res - trees[:, 1, None, None])
    valid = (cx >= 0) & (cx < g) & (cy >= 0) & (cy < g)
    cx = jnp.where(valid, cx, g)  # out of range -> dropped
    cy = jnp.where(valid, cy, g)
    dmin = jnp.full((g, g), jnp.inf, jnp.float32).at[cx, cy].min(dist, mode="drop")
    centres = (jnp.arange(g, dtype=jnp.float32) + 0.5) * res
    wall = jnp.minimum(centres, cfg.room_size - centres)
    wall_d = jnp.minimum(wall[:, None], wall[None, :])  # distance of cell centre to nearest wall
    blocked = (dmin < r_block) | (wall_d < cfg.robot_radius)
    band = (dmin < r_band) | (wall_d < cfg.robot_radius + pcfg.margin)
    w = jnp.where(band, pcfg.margin_weight, 1.0).astype(jnp.float32)
    return jnp.where(blocked, jnp.inf, w)


def _relax(f: jax.Array, w: jax.Array, res: float) -> jax.Array:
    g = f.shape[0]
    p = jnp.pad(f, 1, constant_values=jnp.inf)
    best = f
    for (dx, dy), ln in zip(_NEIGH, _NEIGH_LEN):
        n = jax.lax.dynamic_slice(p, (1 + dx, 1 + dy), (g, g))
        best = jnp.minimum(best, n + (ln * res) * w)
    return best


def wavefront(trees: jax.Array, goal: jax.Array, cfg: EnvConfig, pcfg: PlannerConfig) -> Plan:
    """trees [M, 2], goal [2] -> Plan with the converged cost-to-goal field (vmap for batches)."""
    g = grid_size(cfg, pcfg)
    w = cost_weights(trees, cfg, pcfg)
    gc = to_cell(goal, cfg, pcfg)
    f0 = jnp.full((g, g), jnp.inf, jnp.float32).at[gc[0], gc[1]].set(0.0)
    w = w.at[gc[0], gc[1]].set(jnp.minimum(w[gc[0], gc[1]], pcfg.margin_weight))
    max_rounds = (4 * g * g) // pcfg.check_every + 1

    def body(carry):
        f, _, k = carry
        f_new = jax.lax.fori_loop(0, pcfg.check_every, lambda _, x: _relax(x, w, pcfg.resolution), f)
        return f_new, jnp.any(f_new != f), k + 1

    def cond(carry):
        _, changed, k = carry
        return changed & (k < max_rounds)

    f, _, _ = jax.lax.while_loop(cond, body, (f0, jnp.array(True), jnp.array(0)))
    return Plan(field=f, weight=w)


def _descend_step(plan: Plan, c: jax.Array, pcfg: PlannerConfig) -> jax.Array:
    """One step down the field from cell c [2] -> next cell [2] (stays at the goal / a pit)."""
    g = plan.field.shape[0]
    d = jnp.asarray(_NEIGH, jnp.int32)
    ln = jnp.asarray(_NEIGH_LEN, jnp.float32) * pcfg.resolution
    n = c[None, :] + d
    inside = jnp.all((n >= 0) & (n < g), axis=-1)
    nc = jnp.clip(n, 0, g - 1)
    wc = plan.weight[c[0], c[1]]
    wc = jnp.where(jnp.isfinite(wc), wc, 1.0)  # robot inside an inflated cell: leave it
    cand = jnp.where(inside, plan.field[nc[:, 0], nc[:, 1]] + ln * wc, jnp.inf)
    k = jnp.argmin(cand)
    move = (plan.field[c[0], c[1]] > 0.0) & jnp.isfinite(cand[k])
    return jnp.where(move, nc[k], c)


def path_from(plan: Plan, pos: jax.Array, n_cells: int, cfg: EnvConfig, pcfg: PlannerConfig) -> jax.Array:
    """pos [2] -> [n_cells + 1, 2] world points: pos, then ``n_cells`` cell centres down the field
    (repeating the last cell once the goal cell is reached)."""
    c0 = to_cell(pos, cfg, pcfg)

    def step(c, _):
        nxt = _descend_step(plan, c, pcfg)
        return nxt, nxt

    _, cells = jax.lax.scan(step, c0, None, length=n_cells, unroll=n_cells <= 32)
    return jnp.concatenate([pos[None, :], cell_centre(cells, pcfg)], axis=0)


def path_length(plan: Plan, start: jax.Array, goal: jax.Array, cfg: EnvConfig, pcfg: PlannerConfig,
                max_cells: int = 1200) -> jax.Array:
    """Euclidean length [m] of the planned path start -> goal (inf if the goal is unreachable)."""
    pts = path_from(plan, start, max_cells, cfg, pcfg)
    seg = jnp.sum(jnp.linalg.norm(jnp.diff(pts, axis=0), axis=-1))
    last = pts[-1]
    total = seg + jnp.linalg.norm(goal - last)
    reached = plan.field[to_cell(last, cfg, pcfg)[0], to_cell(last, cfg, pcfg)[1]] == 0.0
    return jnp.where(reached & solvable(plan, start, cfg, pcfg), total, jnp.inf)


def solvable(plan: Plan, start: jax.Array, cfg: EnvConfig, pcfg: PlannerConfig) -> jax.Array:
    """[] bool: the start cell has a finite cost-to-goal."""
    c = to_cell(start, cfg, pcfg)
    return jnp.isfinite(plan.field[c[0], c[1]])

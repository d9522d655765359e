"""The privileged expert: Pure Pursuit on the wavefront planner's shortest path.

Each step (all jit/vmap-able):
1. path: descend the episode's distance field from the robot's cell for ``path_cells`` cells
   (``planner.path_from``) - the shortest path from wherever the robot is, so tracking errors never
   invalidate the plan;
2. lookahead point: the farthest path point within ``lookahead`` (3.0 m) such that it and every
   earlier point are in line of sight (the straight segment from the robot keeps robot radius +
   ``los_margin`` off every tree), which stops Pure Pursuit from cutting corners through trees; the
   goal itself when it is within the lookahead and in sight;
3. command: theta_err = bearing of the lookahead point in the body frame,
   vyaw = clip(kp * theta_err, +-w_max), vx = v_max * max(cos theta_err, MAF) * slow,
   slow = clip(goal_distance / slowdown_dist, slowdown_min, 1), vy = 0.
   MAF 0.3 = smooth always-forward expert, MAF 0.0 = stop and rotate;
4. safety (ours): vx <= (clear straight-ahead length, probed up to 1 m) / ``safety_horizon``, so
   the robot never sweeps into a tree while its heading still disagrees with the chord (the chord
   is checked in step 2, the swept path is not); with nothing clear it rotates in place.

Expert layers (plugins, ``dataset.expert_layers``): ``layer(quantities, command [3]) -> command [3]``
applied in order to the command of step 4, then clipped to the command box; the result is what the
env executes AND what is labelled (``make_expert(env, config, layers)``). ``quantities`` is
:func:`expert_quantities` (documented in navlab.sim.expert_quantities).
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp

from navlab.sim import planner
from navlab.sim.config import ExpertConfig, default_expert_config
from navlab.sim.env import NavEnv, State, to_body_frame
from navlab.sim.expert_quantities import EXPERT_QUANTITIES
from navlab.sim.plugin_tables import instantiate

#: Expert-layer factories registered by plugins, by name: ``factory(**params) -> layer``. Filled in the
#: job process by navlab.lab.trainers.install_plugins (navlab.sim never imports the lab).
PLUGIN_EXPERT_LAYERS: dict[str, Callable] = {}
Layer = Callable[[dict, jax.Array], jax.Array]


_PROBE = jnp.asarray([0.15, 0.3, 0.45, 0.6, 0.8, 1.0], jnp.float32)


def segment_clear(p: jax.Array, qs: jax.Array, trees: jax.Array, dist: float) -> jax.Array:
    """p [2], qs [K, 2], trees [M, 2] -> [K] bool: segment p->q keeps ``dist`` from every centre."""
    d = qs - p  # [K, 2]
    rel = trees - p  # [M, 2]
    dd = jnp.maximum(jnp.sum(d * d, axis=-1), 1e-12)  # [K]
    s = jnp.clip((rel @ d.T) / dd[None, :], 0.0, 1.0)  # [M, K]
    closest = p[None, None, :] + s[..., None] * d[None, :, :]
    gap2 = jnp.sum((trees[:, None, :] - closest) ** 2, axis=-1)
    return jnp.all(gap2 >= dist * dist, axis=0)


def resolve_layers(refs: Sequence[tuple[str, Mapping[str, float]]]) -> tuple[Layer, ...]:
    """[(name, params), ...] -> the layers, each ``PLUGIN_EXPERT_LAYERS[name](**params)``."""
    return tuple(instantiate(PLUGIN_EXPERT_LAYERS, "expert_layer", name, params,
                             "layer(quantities, command) -> command") for name, params in refs)


def expert_quantities(env: NavEnv, state: State, command: jax.Array) -> dict[str, jax.Array]:
    """What an expert layer may see at ``state`` (one env; keys and shapes: EXPERT_QUANTITIES)."""
    cfg = env.config
    pose = env.body.pose(state.body)
    trees = state.episode.forest.trees
    mask = state.episode.forest.mask
    body = to_body_frame(trees, pose)
    clearance = jnp.where(mask, jnp.linalg.norm(body, axis=-1) - cfg.tree_radius - cfg.robot_radius, 1e3)
    i = jnp.argmin(clearance)
    goal = to_body_frame(state.episode.goal, pose)
    q = {"obs": state.obs, "command": command, "pose": pose, "goal_dist": jnp.linalg.norm(goal),
         "goal_bearing": jnp.arctan2(goal[1], goal[0]), "nearest_dist": clearance[i],
         "nearest_bearing": jnp.arctan2(body[i, 1], body[i, 0]), "trees_body": body,
         "tree_mask": mask.astype(jnp.float32)}
    assert set(q) == set(EXPERT_QUANTITIES), "expert_quantities and EXPERT_QUANTITIES must list the same keys"
    return {k: jnp.asarray(v, jnp.float32) for k, v in q.items()}


def with_layers(env: NavEnv, act: Callable[[State], jax.Array], layers: Sequence[Layer]) -> Callable[[State], jax.Array]:
    """``act`` followed by the expert layers in order, clipped to the command box."""
    if not layers:
        return act

    def layered(state: State) -> jax.Array:
        command = act(state)
        q = expert_quantities(env, state, command)
        for layer in layers:
            command = jnp.reshape(jnp.asarray(layer(q, command), jnp.float32), (3,))
        return jnp.clip(command, env.cmd_low, env.cmd_high)

    return layered


def make_expert(env: NavEnv, config: ExpertConfig | None = None,
                layers: Sequence[Layer] = ()) -> Callable[[State], jax.Array]:
    """Return ``act(state) -> command [3]`` for an env made with ``privileged=True``, with the expert
    layers (see :func:`resolve_layers`) applied in order."""
    if not env.privileged:
        raise ValueError("the expert needs the planner's field: build the env with make_env(..., privileged=True)")
    ec = config or default_expert_config()
    cfg, pcfg = env.config, env.planner_config
    keep = cfg.tree_radius + cfg.robot_radius + ec.los_margin

    def act(state: State) -> jax.Array:
        pose = env.body.pose(state.body)
        pos = pose[:2]
        goal = state.episode.goal
        trees = state.episode.forest.trees
        pts = planner.path_from(state.plan, pos, ec.path_cells, cfg, pcfg)[1:]  # [K, 2]
        near = jnp.linalg.norm(pts - pos, axis=-1) <= ec.lookahead
        seen = segment_clear(pos, pts, trees, keep)
        ok = jnp.cumprod((near & seen).astype(jnp.int32)).astype(bool)
        ok = ok.at[0].set(True)
        idx = jnp.max(jnp.where(ok, jnp.arange(pts.shape[0]), 0))
        target = pts[idx]
        d_goal = jnp.linalg.norm(goal - pos)
        goal_seen = segment_clear(pos, goal[None], trees, keep)[0]
        target = jnp.where((d_goal <= ec.lookahead) & goal_seen, goal, target)
        rel = to_body_frame(target, pose)
        theta = jnp.arctan2(rel[1], rel[0])
        vyaw = jnp.clip(ec.kp * theta, -ec.w_max, ec.w_max)
        slow = jnp.clip(d_goal / ec.slowdown_dist, ec.slowdown_min, 1.0)
        vx = ec.v_max * jnp.maximum(jnp.cos(theta), ec.maf) * slow
        # safety: never drive further ahead than the straight line along the heading is clear
        ahead = pos + _PROBE[:, None] * jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
        free = segment_clear(pos, ahead, trees, cfg.tree_radius + cfg.robot_radius + ec.safety_margin)
        free_len = jnp.max(jnp.where(jnp.cumprod(free.astype(jnp.int32)).astype(bool), _PROBE, 0.0))
        vx = jnp.minimum(vx, free_len / ec.safety_horizon)
        return jnp.stack([vx, jnp.zeros_like(vx), vyaw])

    return with_layers(env, act, layers)

"""The forest navigation environment, pure-functional JAX (Brax / MuJoCo Playground style).

    env = make_env(default_config())
    state = jax.jit(env.reset)(key)                 # one episode; vmap for a batch
    state = jax.jit(env.step)(state, action)

Spec (all per environment; add a leading batch axis under vmap):
- action [3] f32: body-frame command (vx, vy, vyaw), clipped to vx in [0, 1.5] m/s,
  vy in [-0.6, 0.6] m/s, vyaw in [-1.2, 1.2] rad/s; 50 Hz. A non-finite action ends the episode with
  outcome INVALID_ACTION (a failure), it is never clipped into a number.
- observation [75] f32:
    [0]      goal distance / (30 sqrt 2), clipped to [0, 1]
    [1]      heading to goal in the body frame / pi, in [-1, 1] (positive = goal to the left)
    [2:66]   LiDAR ranges / 10 m in [0, 1], beam i at body angle 2 pi i / 64 (0 = ahead, CCW)
    [66:75]  previous three clipped commands, most recent first, raw units (vx, vy, vyaw) x 3
- reward [] = sum of scale * term, terms in ``state.metrics["reward/<term>"]`` (unscaled):
    goal (1 on success), progress (goal-distance decrease, m), collision (1), fall (1),
    smoothness (||c_t - c_{t-1}||^2)
- termination: outcome SUCCESS (within 0.5 m of the goal), COLLISION (robot disc touches a tree or
  wall), FALL (body fell), TIMEOUT (3000 steps), INVALID_ACTION; first match in the order
  invalid, collision, fall, success, timeout. ``done = outcome != RUNNING``.
- ``state.t`` steps taken, ``state.path_length`` metres travelled; ``state.plan`` holds the
  privileged planner's field when the env was made with ``privileged=True`` (else None).

``step`` does not auto-reset; ``step_frozen`` leaves finished episodes unchanged (for rollouts of
whole episodes in a fixed-length loop); ``step_autoreset`` starts a new episode in place when one
ends (for trainers such as PPO), keeping the finished episode's outcome in ``state.info``:
    info["final_outcome"] [] i32, info["final_t"] [] i32 (episode length, steps),
    info["final_path_length"] [] m, info["final_obs"] [75] (the terminal observation, e.g. for
    bootstrapping a timeout) - valid where ``done``; zeros in a fresh ``reset`` state.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from navlab.sim import forest as forest_lib
from navlab.sim import lidar, planner
from navlab.sim.bodies import make_body
from navlab.sim.config import EnvConfig, PlannerConfig, default_planner_config, validate_env_config
from navlab.sim.forest import Episode
from navlab.sim.struct import pytree_dataclass

RUNNING, SUCCESS, COLLISION, TIMEOUT, FALL, INVALID_ACTION = 0, 1, 2, 3, 4, 5
OUTCOMES = {RUNNING: "running", SUCCESS: "success", COLLISION: "collision", TIMEOUT: "timeout",
            FALL: "fall", INVALID_ACTION: "invalid_action"}
REWARD_TERMS = ("goal", "progress", "collision", "fall", "smoothness")


@pytree_dataclass
class State:
    """body: body state pytree; episode: Episode (forest [M, 2], start, goal ...); obs [75];
    reward []; done [] bool; outcome [] i32; t [] i32; path_length [] m; goal_dist [] m;
    cmd_hist [3, 3] (most recent first); metrics: dict of [] reward terms; plan: Plan or None;
    info: the last finished episode's final_outcome / final_t / final_path_length / final_obs
    (written by ``step_autoreset``)."""

    body: Any
    episode: Episode
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    outcome: jax.Array
    t: jax.Array
    path_length: jax.Array
    goal_dist: jax.Array
    cmd_hist: jax.Array
    metrics: dict
    plan: Any = None
    info: dict | None = None


class NavEnv:
    """Forest navigation with a pluggable body. Config is static (hashable, never mutated)."""

    def __init__(self, config: EnvConfig, planner_config: PlannerConfig | None = None,
                 privileged: bool = False, body_config: Any = None):
        self.config = validate_env_config(config)
        self.planner_config = planner_config or default_planner_config()
        self.privileged = privileged
        self.body = make_body(config.body, body_config, dt=config.ctrl_dt)
        c = config
        self.cmd_low = jnp.asarray([c.vx_range[0], c.vy_range[0], c.vyaw_range[0]], jnp.float32)
        self.cmd_high = jnp.asarray([c.vx_range[1], c.vy_range[1], c.vyaw_range[1]], jnp.float32)

    @property
    def observation_size(self) -> int:
        return self.config.obs_size

    @property
    def action_size(self) -> int:
        return 3

    # ---- reset -------------------------------------------------------------------------------
    def reset(self, key: jax.Array, density: jax.Array | float | None = None) -> State:
        """key -> State of a fresh episode at ``density`` (default config.density; may be traced)."""
        k_episode, k_body = jax.random.split(key)
        del key
        density = self.config.density if density is None else density
        episode = forest_lib.sample_episode(k_episode, density, self.config)
        return self.reset_to(episode, k_body)

    def reset_to(self, episode: Episode, key: jax.Array) -> State:
        """Start the given (e.g. fixed evaluation) episode."""
        pose = jnp.concatenate([episode.start, episode.start_yaw[None]])
        body = self.body.reset(key, pose)
        plan = None
        if self.privileged:
            plan = planner.wavefront(episode.forest.trees, episode.goal, self.config, self.planner_config)
        cmd_hist = jnp.zeros((3, 3), jnp.float32)
        dist = jnp.linalg.norm(episode.goal - episode.start)
        zero = jnp.zeros((), jnp.float32)
        return State(
            body=body, episode=episode, obs=self._observe(body, episode, cmd_hist), reward=zero,
            done=jnp.zeros((), bool), outcome=jnp.zeros((), jnp.int32), t=jnp.zeros((), jnp.int32),
            path_length=zero, goal_dist=dist, cmd_hist=cmd_hist,
            metrics={f"reward/{k}": zero for k in REWARD_TERMS}, plan=plan,
            info={"final_outcome": jnp.zeros((), jnp.int32), "final_t": jnp.zeros((), jnp.int32),
                  "final_path_length": zero, "final_obs": jnp.zeros((self.config.obs_size,), jnp.float32)},
        )

    # ---- step --------------------------------------------------------------------------------
    def step(self, state: State, action: jax.Array) -> State:
        """state, action [3] -> next State (see the module docstring for the spec)."""
        c = self.config
        invalid = ~jnp.all(jnp.isfinite(action))
        cmd = jnp.clip(jnp.where(invalid, 0.0, action), self.cmd_low, self.cmd_high)
        body = self.body.step(state.body, cmd)
        pose = self.body.pose(body)
        pos = pose[:2]
        old_pos = self.body.pose(state.body)[:2]
        trees = state.episode.forest.trees
        collision = forest_lib.collides(pos, trees, c)
        fell = self.body.fallen(body)
        dist = jnp.linalg.norm(state.episode.goal - pos)
        success = dist <= c.goal_radius
        t = state.t + 1
        timeout = t >= c.episode_steps
        outcome = jnp.select(
            [invalid, collision, fell, success, timeout],
            [INVALID_ACTION, COLLISION, FALL, SUCCESS, TIMEOUT], RUNNING).astype(jnp.int32)
        terms = {
            "goal": (outcome == SUCCESS).astype(jnp.float32),
            "progress": state.goal_dist - dist,
            "collision": (outcome == COLLISION).astype(jnp.float32),
            "fall": (outcome == FALL).astype(jnp.float32),
            "smoothness": jnp.sum((cmd - state.cmd_hist[0]) ** 2),
        }
        scales = c.rewards
        reward = sum(getattr(scales, k) * v for k, v in terms.items())
        cmd_hist = jnp.concatenate([cmd[None], state.cmd_hist[:2]], axis=0)
        return state.replace(
            body=body, obs=self._observe(body, state.episode, cmd_hist), reward=reward,
            done=outcome != RUNNING, outcome=outcome, t=t,
            path_length=state.path_length + jnp.linalg.norm(pos - old_pos), goal_dist=dist,
            cmd_hist=cmd_hist, metrics={f"reward/{k}": v for k, v in terms.items()},
        )

    def step_frozen(self, state: State, action: jax.Array) -> State:
        """Like ``step`` but an episode already done stays exactly as it was."""
        new = self.step(state, action)
        keep = state.done
        sel = lambda a, b: jnp.where(keep, a, b)
        dyn = ("body", "obs", "reward", "outcome", "t", "path_length", "goal_dist", "cmd_hist", "metrics")
        changes = {k: jax.tree_util.tree_map(sel, getattr(state, k), getattr(new, k)) for k in dyn}
        return new.replace(done=state.done | new.done, **changes)

    def step_autoreset(self, state: State, action: jax.Array, key: jax.Array,
                       fresh: State | None = None) -> State:
        """state, action [3], key -> State; where the step ends the episode the env restarts in place.

        The returned state is the transition's ``reward``, ``done``, ``outcome`` and ``metrics``, and
        where ``done`` the new episode's everything else (obs, body, episode, t = 0, path_length 0,
        cmd_hist, plan) with the finished episode's final_outcome / final_t / final_path_length /
        final_obs in ``info`` (Brax / Playground convention: ``obs`` is the next episode's first
        observation). The next episode is ``reset(key)`` at ``config.density``, or ``fresh`` (a
        State from ``reset``/``reset_to``, e.g. drawn from a precomputed pool) if given. Under
        ``vmap`` the reset is computed for every env each step and selected; a privileged env would
        recompute the planner field every step, so pass ``fresh`` from a pool there."""
        new = self.step(state, action)
        if fresh is None:
            fresh = self.reset(key)
        done = new.done
        sel = lambda a, b: jnp.where(done, a, b)
        nxt = jax.tree_util.tree_map(sel, fresh, new)
        info = {"final_outcome": jnp.where(done, new.outcome, state.info["final_outcome"]),
                "final_t": jnp.where(done, new.t, state.info["final_t"]),
                "final_path_length": jnp.where(done, new.path_length, state.info["final_path_length"]),
                "final_obs": jnp.where(done, new.obs, state.info["final_obs"])}
        return nxt.replace(reward=new.reward, done=done, outcome=new.outcome, metrics=new.metrics, info=info)

    # ---- observation -------------------------------------------------------------------------
    def lidar(self, body_state: Any, trees: jax.Array) -> jax.Array:
        """[n_beams] ranges in metres."""
        pose = self.body.pose(body_state)
        return lidar.cast(pose[:2], pose[2], trees, self.config)

    def _observe(self, body_state: Any, episode: Episode, cmd_hist: jax.Array) -> jax.Array:
        c = self.config
        pose = self.body.pose(body_state)
        rel = episode.goal - pose[:2]
        dist = jnp.linalg.norm(rel)
        heading = jnp.arctan2(rel[1], rel[0]) - pose[2]
        heading = (heading + jnp.pi) % (2 * jnp.pi) - jnp.pi
        ranges = lidar.cast(pose[:2], pose[2], episode.forest.trees, c)
        return jnp.concatenate([
            jnp.clip(dist / c.goal_dist_norm, 0.0, 1.0)[None],
            jnp.clip(heading / jnp.pi, -1.0, 1.0)[None],
            ranges / c.lidar_range,
            cmd_hist.reshape(-1),
        ]).astype(jnp.float32)

    def privileged_observation(self, state: State, n_cells: int = 24) -> dict:
        """For critics and experts: trees [M, 2] and mask [M] in the world frame, goal [2], pose [3],
        and (privileged env only) waypoints [n_cells + 1, 2], the planner's path in the body frame."""
        pose = self.body.pose(state.body)
        out = {"trees": state.episode.forest.trees, "mask": state.episode.forest.mask,
               "goal": state.episode.goal, "pose": pose}
        if state.plan is not None:
            pts = planner.path_from(state.plan, pose[:2], n_cells, self.config, self.planner_config)
            out["waypoints"] = to_body_frame(pts, pose)
        return out


def to_body_frame(points: jax.Array, pose: jax.Array) -> jax.Array:
    """points [..., 2] world -> body frame of pose [3]."""
    d = points - pose[:2]
    cy, sy = jnp.cos(pose[2]), jnp.sin(pose[2])
    return jnp.stack([cy * d[..., 0] + sy * d[..., 1], -sy * d[..., 0] + cy * d[..., 1]], axis=-1)


def make_env(config: EnvConfig | None = None, *, privileged: bool = False,
             planner_config: PlannerConfig | None = None, body_config: Any = None) -> NavEnv:
    """Build the environment (config defaults to ``default_config()``)."""
    from navlab.sim.config import default_config

    return NavEnv(config or default_config(), planner_config, privileged, body_config)

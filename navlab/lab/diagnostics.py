"""Diagnostics: named analyses of a trained seed, run as ``diagnose`` jobs (never in the server).

A diagnostic is a component of kind ``diagnostic``: ``fn(subject, **params) -> dict`` (JSON-able).
`Subject` holds the policy and knows how to record it on the fixed evaluation episodes; files a
diagnostic writes go in ``subject.out_dir`` (the job's run folder) and are registered with
``subject.artefact(path, kind)``. A workspace plugin adds one with the same call as the built-ins::

    from navlab.lab.components import register

    @register("diagnostic", "mean-speed", params={"episodes": "episodes per density (int)"})
    def mean_speed(subject, episodes=5):
        rec = subject.record(episodes=episodes)
        return {"mean_vx": float(rec.cmd[..., 0][rec.alive].mean())}

Built-ins: ``failure-modes``, ``action-distribution``, ``lidar-sensitivity``, ``rollout``.
Episodes are the first ``episodes`` of the pinned evaluation sweep's episodes at each density (the
sweep's episode ``i`` at density ``d`` is the same forest here and in `navlab.sim.evaluation`); the
evaluation's own code is reused (``evaluation_set``), never changed. Recording runs the same
``reset_to`` / ``step_frozen`` as its ``rollout`` but keeps every step.

JAX is imported inside the functions, so importing this module (the server does, to list the
built-ins) stays free of it.
"""

from __future__ import annotations

import inspect
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navlab.lab.components import ComponentError, get, register
from navlab.lab.replicates import seed_result
from navlab.sim.config import EVAL_DENSITIES, default_config

OUTCOME_NAMES = {0: "running", 1: "success", 2: "collision", 3: "timeout", 4: "fall", 5: "invalid_action"}
AXES = ("vx", "vy", "vyaw")
CHUNK_STEPS = 250


class DiagnosticError(ComponentError):
    """A diagnostic that cannot run as asked (bad parameters, no such episode, a bad result)."""


# -- recording ------------------------------------------------------------------------------------


@dataclass
class Recording:
    """Every step of B episodes, padded to T steps (``alive`` marks the real ones).

    density [B], index [B] (episode index at its density in the sweep), pose [B, T, 3] (x, y, yaw
    before the step's command), cmd [B, T, 3] (the policy's command, raw), goal_dist [B, T] m,
    alive [B, T] bool, obs [B, T, 75] or None, outcome [B] codes (0 = still running at max_steps),
    steps [B], final_pose [B, 3], path_length [B] m; trees [B, M, 2], mask [B, M], start [B, 2],
    goal [B, 2] of the forests; ctrl_dt s."""

    density: np.ndarray
    index: np.ndarray
    pose: np.ndarray
    cmd: np.ndarray
    goal_dist: np.ndarray
    alive: np.ndarray
    obs: np.ndarray | None
    outcome: np.ndarray
    steps: np.ndarray
    final_pose: np.ndarray
    path_length: np.ndarray
    trees: np.ndarray
    mask: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    ctrl_dt: float

    def outcome_name(self, b: int) -> str:
        return OUTCOME_NAMES.get(int(self.outcome[b]), str(int(self.outcome[b])))


def _densities(densities: Any) -> tuple[float, ...]:
    if densities is None:
        return EVAL_DENSITIES
    values = tuple(float(d) for d in (densities if isinstance(densities, (list, tuple)) else [densities]))
    bad = [d for d in values if d not in EVAL_DENSITIES]
    if bad or not values:
        raise DiagnosticError(f"densities {list(values)} must be evaluation densities: {list(EVAL_DENSITIES)}")
    return values


def _positive(name: str, value: Any, most: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1 or (most and value > most):
        raise DiagnosticError(f"{name} {value!r} must be an integer in [1, {most or '...'}]")
    return int(value)


def record(policy_fn: Callable, params: Any, *, densities: Any = None, episodes: int = 5,
           indices: list[int] | None = None, max_steps: int | None = None, keep_obs: bool = False,
           body: str = "kinematic", progress: Callable[[float, str], None] | None = None) -> Recording:
    """Run ``policy_fn(params, obs [75]) -> command [3]`` on the sweep's episodes and keep every step.

    ``indices`` (episode indices at each density, default ``range(episodes)``) pick the episodes."""
    import jax
    import jax.numpy as jnp

    from navlab.sim.env import make_env
    from navlab.sim.evaluation import EvalConfig, evaluation_set

    densities = _densities(densities)
    indices = list(range(_positive("episodes", episodes, 100))) if indices is None else [int(i) for i in indices]
    if not indices or min(indices) < 0 or max(indices) >= 100:
        raise DiagnosticError(f"episode indices {indices} must lie in [0, 99] (the sweep has 100 per density)")
    n = max(indices) + 1
    es = evaluation_set(EvalConfig(episodes=n, body=body))
    env = make_env(es["config"])
    max_steps = _positive("max_steps", max_steps or env.config.episode_steps, env.config.episode_steps)
    dens_all = np.asarray(es["density"])
    pick = np.concatenate([np.flatnonzero(np.isclose(dens_all, d))[indices] for d in densities])
    episodes_b = jax.tree_util.tree_map(lambda x: x[pick], es["episodes"])
    b = len(pick)
    keys = jax.random.split(jax.random.PRNGKey(0), b)  # as evaluation.rollout resets them
    state = jax.jit(jax.vmap(env.reset_to))(episodes_b, keys)

    chunk = _chunk_fn(env, policy_fn, max_steps, keep_obs)
    pieces, k = [], 0
    while k < max_steps and not bool(jnp.all(state.done)):
        state, out = chunk(params, state, k)
        pieces.append(jax.tree_util.tree_map(np.asarray, out))
        k += CHUNK_STEPS
        if progress:
            progress(min(k, max_steps) / max_steps, f"recorded {min(k, max_steps)} of {max_steps} steps")
    steps = np.asarray(state.t)
    cut = int(steps.max()) if b else 0
    cat = {key: np.concatenate([p[key] for p in pieces], axis=0).swapaxes(0, 1)[:, :cut] for key in pieces[0]}
    ep = episodes_b
    return Recording(
        density=dens_all[pick].astype(np.float32), index=np.tile(np.asarray(indices), len(densities)),
        pose=cat["pose"], cmd=cat["cmd"], goal_dist=cat["goal_dist"], alive=cat["alive"].astype(bool),
        obs=cat.get("obs"), outcome=np.asarray(state.outcome), steps=steps,
        final_pose=np.asarray(jax.vmap(env.body.pose)(state.body)), path_length=np.asarray(state.path_length),
        trees=np.asarray(ep.forest.trees), mask=np.asarray(ep.forest.mask), start=np.asarray(ep.start),
        goal=np.asarray(ep.goal), ctrl_dt=float(env.config.ctrl_dt))


_CHUNKS: dict = {}


def _chunk_fn(env, policy_fn: Callable, max_steps: int, keep_obs: bool) -> Callable:
    """jit(params, state [B], k0) -> (state, per-step record [CHUNK_STEPS, B, ...]); steps k >= max_steps
    leave the state as it was and are not alive."""
    import jax
    import jax.numpy as jnp

    key = (env.config, policy_fn, max_steps, keep_obs)
    if key in _CHUNKS:
        return _CHUNKS[key]

    def one(p, s, live):
        cmd = policy_fn(p, s.obs)
        out = {"pose": env.body.pose(s.body), "cmd": cmd, "alive": ~s.done & live, "goal_dist": s.goal_dist}
        if keep_obs:
            out["obs"] = s.obs
        nxt = env.step_frozen(s, cmd)
        return jax.tree_util.tree_map(lambda new, old: jnp.where(live, new, old), nxt, s), out

    @jax.jit
    def chunk(p, s, k0):
        def body(c, k):
            return jax.vmap(one, in_axes=(None, 0, None))(p, c, k < max_steps)
        return jax.lax.scan(body, s, k0 + jnp.arange(CHUNK_STEPS))

    _CHUNKS[key] = chunk
    return chunk


# -- the subject a diagnostic examines ------------------------------------------------------------


@dataclass
class Subject:
    """A trained seed: its policy, configuration and the folder its diagnostic writes into."""

    policy_fn: Callable
    params: Any
    config: Any  # navlab.lab.workspace.ExperimentConfig
    out_dir: Path
    checkpoint_hash: str = ""
    progress: Callable[[float, str], None] = lambda fraction, message: None
    artefacts: list[tuple[str, str]] = field(default_factory=list)

    def record(self, **kwargs) -> Recording:
        """`record` for this policy (same keywords: densities, episodes, indices, max_steps, keep_obs)."""
        kwargs.setdefault("body", getattr(self.config, "body", "kinematic"))
        kwargs.setdefault("progress", lambda f, m: self.progress(0.05 + 0.8 * f, m))
        return record(self.policy_fn, self.params, **kwargs)

    def artefact(self, path: str | Path, kind: str) -> str:
        """Register a file the diagnostic wrote; it must lie in ``out_dir``."""
        resolved = Path(path).resolve()
        if not resolved.is_relative_to(self.out_dir.resolve()):
            raise DiagnosticError(f"artefact {path} lies outside the job's folder {self.out_dir}; write it there")
        self.artefacts.append((str(resolved), kind))
        return str(path)

    def write_json(self, name: str, data: dict) -> str:
        path = self.out_dir / name
        path.write_text(json.dumps(data, indent=1, sort_keys=True, default=_jsonable))
        return self.artefact(path, "diagnostic-json")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON-able")


def _rate(mask: np.ndarray) -> float | None:
    """The fraction of True in `mask`; None (JSON null) when it is empty."""
    return float(np.mean(mask)) if mask.size else None


def _stat(fn: Callable, v: np.ndarray) -> float | None:
    return float(fn(v)) if len(v) else None


# -- (a) failure modes ----------------------------------------------------------------------------


def collision_angle_deg(pose: np.ndarray, trees: np.ndarray, mask: np.ndarray) -> float:
    """Bearing of the nearest obstacle surface (tree or wall) from pose [3], relative to the heading,
    in degrees in (-180, 180]: 0 = straight ahead, +90 = on the left."""
    cfg = default_config()
    p = pose[:2]
    t = trees[mask]
    cands = [(p[0], np.pi), (p[1], -np.pi / 2), (cfg.room_size - p[0], 0.0), (cfg.room_size - p[1], np.pi / 2)]
    if len(t):
        d = np.linalg.norm(t - p, axis=1) - cfg.tree_radius
        k = int(np.argmin(d))
        cands.append((d[k], math.atan2(t[k, 1] - p[1], t[k, 0] - p[0])))
    bearing = min(cands, key=lambda c: c[0])[1] - pose[2]
    deg = math.degrees((bearing + math.pi) % (2 * math.pi) - math.pi)
    return 180.0 if deg == -180.0 else deg


def stuck_episodes(rec: Recording, window_s: float, progress_m: float) -> np.ndarray:
    """[B] bool: a failed episode whose goal distance fell by less than `progress_m` over its last
    `window_s` seconds (the whole episode when it was shorter)."""
    window = max(1, int(round(window_s / rec.ctrl_dt)))
    out = np.zeros(len(rec.outcome), bool)
    for b in range(len(out)):
        n = int(rec.steps[b])
        if n == 0 or rec.outcome[b] == 1:
            continue
        start = rec.goal_dist[b, max(0, n - window)]
        end = float(np.linalg.norm(rec.goal[b] - rec.final_pose[b, :2]))
        out[b] = start - end < progress_m
    return out


@register("diagnostic", "failure-modes", params={
    "episodes": "episodes per density (int, default 10)", "densities": "evaluation densities (default all six)",
    "stuck_window_s": "seconds looked back for 'stuck' (5.0)", "stuck_progress_m": "progress below this is "
    "stuck (0.5 m)", "angle_bins": "collision-angle histogram bins over 360 degrees (12)",
    "max_steps": "steps per episode (3000; fewer leaves some 'running')"},
    description="success / collision / timeout rates per density, collision angle vs heading, stuck episodes")
def failure_modes(subject: Subject, episodes: int = 10, densities: Any = None, stuck_window_s: float = 5.0,
                  stuck_progress_m: float = 0.5, angle_bins: int = 12, max_steps: int | None = None) -> dict:
    """Failure-mode breakdown per density: outcome rates, collision bearings, stuck episodes."""
    angle_bins = _positive("angle_bins", angle_bins, 72)
    rec = subject.record(densities=densities, episodes=episodes, max_steps=max_steps)
    stuck = stuck_episodes(rec, float(stuck_window_s), float(stuck_progress_m))
    angles = np.full(len(rec.outcome), np.nan)
    for b in np.flatnonzero(rec.outcome == 2):
        angles[b] = collision_angle_deg(rec.final_pose[b], rec.trees[b], rec.mask[b])
    edges = np.linspace(-180.0, 180.0, angle_bins + 1)

    def angle_summary(a: np.ndarray) -> dict:
        a = a[np.isfinite(a)]
        return {"counts": np.histogram(a, edges)[0].tolist(), "n": int(len(a)),
                "frontal": _rate(np.abs(a) <= 45), "side": _rate((np.abs(a) > 45) & (np.abs(a) < 135)),
                "rear": _rate(np.abs(a) >= 135)}

    per = {}
    for d in sorted(set(rec.density.tolist())):
        sel = np.isclose(rec.density, d)
        o = rec.outcome[sel]
        per[str(round(d, 4))] = {
            "episodes": int(sel.sum()),
            **{name: _rate(o == code) for code, name in OUTCOME_NAMES.items() if code or (o == 0).any()},
            "stuck": _rate(stuck[sel]), "stuck_of_timeouts": _rate(stuck[sel & (rec.outcome == 3)]),
            "collision_angle": angle_summary(angles[sel]),
        }
    result = {
        "per_density": per,
        "collision_angle": {"bin_edges_deg": edges.tolist(), **angle_summary(angles)},
        "episodes": [{"density": round(float(rec.density[b]), 4), "index": int(rec.index[b]),
                      "outcome": rec.outcome_name(b), "steps": int(rec.steps[b]), "stuck": bool(stuck[b]),
                      "collision_angle_deg": None if np.isnan(angles[b]) else round(float(angles[b]), 2)}
                     for b in range(len(rec.outcome))],
        "definitions": {
            "collision_angle": "bearing of the nearest obstacle surface at the collision, relative to the heading "
                               "(0 ahead, +90 left); frontal |a| <= 45, side 45..135, rear >= 135",
            "stuck": f"a failed episode whose goal distance fell by less than {stuck_progress_m} m over its last "
                     f"{stuck_window_s} s",
            "running": "still running at max_steps (only when max_steps < 3000)"},
    }
    from navlab.sim.plots import failure_modes_png

    subject.artefact(failure_modes_png(result, subject.out_dir / "failure-modes.png"), "plot")
    return result


# -- (b) action distribution ----------------------------------------------------------------------


def _cmd_ranges() -> dict[str, tuple[float, float]]:
    c = default_config()
    return {"vx": c.vx_range, "vy": c.vy_range, "vyaw": c.vyaw_range}


@register("diagnostic", "action-distribution", params={
    "episodes": "episodes per density (int, default 5)", "densities": "evaluation densities (default all six)",
    "bins": "histogram bins per axis over its command range (30)", "max_steps": "steps per episode (3000)"},
    description="histograms of vx, vy, vyaw over the driven steps; fraction of exactly-zero lateral commands")
def action_distribution(subject: Subject, episodes: int = 5, densities: Any = None, bins: int = 30,
                        max_steps: int | None = None) -> dict:
    """Histograms of the commanded vx, vy, vyaw; saturation; the fraction of exactly-zero vy."""
    bins = _positive("bins", bins, 200)
    rec = subject.record(densities=densities, episodes=episodes, max_steps=max_steps)
    cmds = rec.cmd[rec.alive]  # [S, 3]
    finite = np.all(np.isfinite(cmds), axis=1)
    cmds = cmds[finite]
    axes = {}
    for k, (name, (lo, hi)) in enumerate(_cmd_ranges().items()):
        v = cmds[:, k]
        edges = np.linspace(lo, hi, bins + 1)
        axes[name] = {"bin_edges": edges.tolist(), "counts": np.histogram(np.clip(v, lo, hi), edges)[0].tolist(),
                      "mean": _stat(np.mean, v), "std": _stat(np.std, v), "min": _stat(np.min, v),
                      "max": _stat(np.max, v),
                      "at_limit_fraction": _rate((v <= lo) | (v >= hi))}
    per = {}
    for d in sorted(set(rec.density.tolist())):
        sel = rec.alive & np.isclose(rec.density, d)[:, None]
        c = rec.cmd[sel]
        c = c[np.all(np.isfinite(c), axis=1)]
        per[str(round(d, 4))] = {"steps": int(len(c)), "zero_lateral_fraction": _rate(c[:, 1] == 0.0),
                                 "mean": dict(zip(AXES, c.mean(0).tolist() if len(c) else [None] * 3))}
    result = {"steps": int(len(cmds)), "non_finite_steps": int((~finite).sum()), "axes": axes,
              "zero_lateral_fraction": _rate(cmds[:, 1] == 0.0), "per_density": per,
              "definitions": {"zero_lateral_fraction": "steps whose commanded vy is exactly 0.0",
                              "at_limit_fraction": "steps at or beyond the axis's command range"}}
    from navlab.sim.plots import action_histograms_png

    subject.artefact(action_histograms_png(result, subject.out_dir / "action-histograms.png"), "plot")
    return result


# -- (c) LiDAR-to-command sensitivity --------------------------------------------------------------


def sector_of_beams(n_beams: int, sectors: int) -> np.ndarray:
    """[n_beams] sector of each beam; sector k is centred on body angle 360 k / sectors (0 = ahead, CCW)."""
    if n_beams % sectors:
        raise DiagnosticError(f"sectors {sectors} must divide the {n_beams} beams")
    width = n_beams // sectors
    return ((np.arange(n_beams) + width // 2) % n_beams) // width


@register("diagnostic", "lidar-sensitivity", params={
    "episodes": "episodes per density whose states are sampled (int, default 3)",
    "densities": "evaluation densities (default all six)", "sectors": "beam sectors (8)",
    "max_states": "states sampled from the rollouts (1000)", "method": "'gradient' or 'finite-difference'",
    "eps": "finite-difference step in normalised range (0.05 = 0.5 m closer)", "max_steps": "steps per episode"},
    description="how much each beam sector moves the command: d command / d sector range, averaged over states")
def lidar_sensitivity(subject: Subject, episodes: int = 3, densities: Any = None, sectors: int = 8,
                      max_states: int = 1000, method: str = "gradient", eps: float = 0.05,
                      max_steps: int | None = None, seed: int = 0) -> dict:
    """Sensitivity of (vx, vy, vyaw) to each LiDAR sector, over states the policy itself visits."""
    import jax
    import jax.numpy as jnp

    if method not in ("gradient", "finite-difference"):
        raise DiagnosticError(f"method {method!r} must be 'gradient' or 'finite-difference'")
    sectors = _positive("sectors", sectors, 64)
    cfg = default_config()
    sector = sector_of_beams(cfg.n_beams, sectors)
    rec = subject.record(densities=densities, episodes=episodes, max_steps=max_steps, keep_obs=True)
    states = rec.obs[rec.alive]
    rng = np.random.default_rng(seed)
    if len(states) > _positive("max_states", max_states):
        states = states[np.sort(rng.choice(len(states), max_states, replace=False))]
    onehot = jnp.asarray(np.eye(sectors, dtype=np.float32)[sector].T)  # [S, 64]
    lo, hi = 2, 2 + cfg.n_beams
    policy = lambda o: subject.policy_fn(subject.params, o)
    if method == "gradient":
        jac = jax.jit(jax.vmap(lambda o: jax.jacfwd(policy)(o)[:, lo:hi] @ onehot.T))  # [N, 3, S]
        sens = np.asarray(jac(jnp.asarray(states)))
    else:
        def fd(o):
            base = policy(o)
            closer = jax.vmap(lambda m: o.at[lo:hi].set(jnp.clip(o[lo:hi] - eps * m, 0.0, 1.0)))(onehot)
            return ((jax.vmap(policy)(closer) - base) / -float(eps)).T  # [3, S]
        sens = np.asarray(jax.jit(jax.vmap(fd))(jnp.asarray(states)))
    subject.progress(0.95, f"sensitivity over {len(states)} states")
    rows = []
    for k in range(sectors):
        rows.append({"sector": k, "centre_deg": round(360.0 * k / sectors, 2),
                     "beams": np.flatnonzero(sector == k).tolist(),
                     "mean_abs": dict(zip(AXES, np.abs(sens[:, :, k]).mean(0).tolist())),
                     "mean": dict(zip(AXES, sens[:, :, k].mean(0).tolist()))})
    result = {"method": method, "states": int(len(states)), "sectors": rows,
              "units": "command units (m/s, rad/s) per unit of normalised range (range / 10 m)",
              "definitions": {"sector": "sector k is centred on body angle 360 k / sectors (0 ahead, CCW; 90 left)",
                              "gradient": "sum over the sector's beams of d command / d normalised range",
                              "finite-difference": f"change of the command when the sector's ranges drop by eps "
                                                   f"({eps}), divided by -eps"}}
    from navlab.sim.plots import sensitivity_png

    subject.artefact(sensitivity_png(result, subject.out_dir / "lidar-sensitivity.png"), "plot")
    return result


# -- (d) rollout recording ------------------------------------------------------------------------


@register("diagnostic", "rollout", params={
    "density": "an evaluation density (0.16)", "indices": "episode indices at that density ([0]; at most 8)",
    "max_steps": "steps per episode (3000)"},
    description="records chosen episodes: poses, commands, LiDAR at every step (.npz) and a top-down PNG each")
def rollout(subject: Subject, density: float = 0.16, indices: list[int] | None = None,
            max_steps: int | None = None) -> dict:
    """Poses, commands and LiDAR of chosen evaluation episodes, saved as rollout.npz, and a PNG each."""
    from navlab.sim.plots import rollout_episode_png

    indices = [0] if indices is None else list(indices)
    if not 1 <= len(indices) <= 8:
        raise DiagnosticError(f"indices {indices} must name 1 to 8 episodes")
    rec = subject.record(densities=[density], indices=indices, max_steps=max_steps, keep_obs=True)
    cfg = default_config()
    path = subject.out_dir / "rollout.npz"
    np.savez_compressed(path, **rollout_arrays(rec, cfg.lidar_range))
    subject.artefact(path, "rollout")
    data = dict(np.load(path))
    episodes = []
    for e in range(len(indices)):
        png = rollout_episode_png(data, e, subject.out_dir / f"episode-{e}.png")
        subject.artefact(png, "plot")
        episodes.append({"episode": e, "density": round(float(rec.density[e]), 4), "index": int(rec.index[e]),
                         "outcome": rec.outcome_name(e), "steps": int(rec.steps[e]),
                         "path_length_m": round(float(rec.path_length[e]), 3), "png": str(png)})
    return {"npz": str(path), "episodes": episodes,
            "arrays": {"pose": "[E, T, 3] x, y, yaw before each step", "cmd": "[E, T, 3] commands",
                       "lidar": "[E, T, 64] ranges in metres", "alive": "[E, T]", "final_pose": "[E, 3]",
                       "trees": "[E, M, 2]", "mask": "[E, M]", "start": "[E, 2]", "goal": "[E, 2]",
                       "outcome": "[E] codes", "steps": "[E]", "density": "[E]", "index": "[E]"}}


def rollout_arrays(rec: Recording, lidar_range: float) -> dict[str, np.ndarray]:
    return {"pose": rec.pose, "cmd": rec.cmd, "lidar": (rec.obs[..., 2:66] * lidar_range).astype(np.float32),
            "alive": rec.alive, "final_pose": rec.final_pose, "trees": rec.trees, "mask": rec.mask,
            "start": rec.start, "goal": rec.goal, "outcome": rec.outcome, "steps": rec.steps,
            "density": rec.density, "index": rec.index}


# -- the diagnose job -----------------------------------------------------------------------------


def check_params(fn: Callable, name: str, params: dict) -> None:
    """Every parameter is one `fn` takes after the subject; else a clear error naming them."""
    sig = inspect.signature(fn)
    rest = list(sig.parameters.values())[1:]
    if any(p.kind is p.VAR_KEYWORD for p in rest):
        return
    valid = [p.name for p in rest]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise DiagnosticError(f"diagnostic {name!r} takes no parameter {unknown}; its parameters: "
                              f"{', '.join(valid) or 'none'}")


def run_diagnostic(ctx, loaded: list[str]) -> dict:
    """The ``diagnose`` job once the promoted toolkit is loaded (`loaded`: what it registered): load the
    trained seed and the card's plugins, run one diagnostic, and write ``diagnostic.json`` (and what the
    diagnostic writes) in the run folder.

    spec: card_id, seed, diagnostic, params, train_job, config (the trained ExperimentConfig),
    workspace (its plugins/ and then its probes/ are loaded, after the toolkit's)."""
    from navlab.lab import components
    from navlab.lab.trainers import load_policy
    from navlab.lab.workspace import PROBES, ExperimentConfig

    spec = ctx.spec
    name, params = spec["diagnostic"], dict(spec.get("params") or {})
    loaded = list(loaded)
    if spec.get("workspace") and Path(spec["workspace"]).is_dir():
        workspace, label = Path(spec["workspace"]), spec.get("card_id") or "workspace"
        loaded += components.load_plugins(workspace, label)
        # Probes are diagnose-only code outside the approved content (see navlab.lab.workspace).
        for probe in sorted((workspace / PROBES).glob("*.py")):
            components.load_file(probe, f"nodrift_probes.{label}.{probe.stem}", f"probe {label}/{probe.name}",
                                 f"probe {probe.name} of workspace {label!r}")
            loaded.append(f"{PROBES}/{probe.name}")
    component = get("diagnostic", name)
    check_params(component.factory, name, params)
    exp = ExperimentConfig.model_validate(spec["config"])
    trained = seed_result(ctx.result_of(spec["train_job"]), spec.get("seed"))
    ctx.progress(0.02, f"loading {trained['checkpoint']}")
    policy_fn, policy_params, checkpoint_hash = load_policy(exp, trained["checkpoint"])
    ctx.run_dir.mkdir(parents=True, exist_ok=True)
    subject = Subject(policy_fn=policy_fn, params=policy_params, config=exp, out_dir=ctx.run_dir,
                      checkpoint_hash=checkpoint_hash, progress=ctx.progress)
    result = component.factory(subject, **params)
    if not isinstance(result, dict):
        raise DiagnosticError(f"diagnostic {name!r} returned {type(result).__name__}; a diagnostic returns a dict")
    record_ = {"diagnostic": name, "source": component.source, "card_id": spec.get("card_id"),
               "seed": spec.get("seed"), "train_job": spec["train_job"], "checkpoint_hash": checkpoint_hash,
               "params": params, "plugins_loaded": loaded, "result": result}
    try:
        text = json.dumps(record_, indent=1, sort_keys=True, default=_jsonable, allow_nan=True)
    except TypeError as exc:
        raise DiagnosticError(f"diagnostic {name!r} returned a result that is not JSON-able: {exc}") from None
    (ctx.run_dir / "diagnostic.json").write_text(text)
    ctx.artefact(ctx.run_dir / "diagnostic.json", "diagnostic")
    for path, kind in subject.artefacts:
        if Path(path).is_file():
            ctx.artefact(path, kind)
    ctx.progress(1.0, f"{name} done")
    return json.loads(text)

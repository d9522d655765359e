"""The evaluation sweep: fixed forests, any policy, per-density rates and the composite.

    result = evaluate(policy_fn, params)        # 6 densities x 100 episodes, batched in one program
    result.composite, result.per_density[0.04]["success"], result.eval_hash

A policy is ``policy_fn(params, obs [75]) -> command [3]`` (jit-able, written for ONE observation;
evaluation vmaps it), or with recurrent state ``policy_fn(params, obs, carry) -> (command, carry)``
when ``init_carry`` is given (a pytree for one environment). Filters wrap policies the same way.
A non-finite command ends its episode as ``invalid_action`` (a failure, reported), never clipped.

Evaluation episodes come from NumPy's PCG64 with a pinned seed (``forest.sample_episode_np``), so
they are bit-identical on CPU, GPU and across jax versions (``forests_hash``); candidates whose goal
the planner cannot reach are skipped (deterministically) and counted in ``rejected_unsolvable``.
``eval_hash`` (in `navlab.sim.sweep`, JAX-free) is the sha256 of this module's and the simulation
modules' source plus the configuration: equal hashes mean a byte-untouched evaluation.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import os
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim import planner
from navlab.sim.config import (EVAL_DENSITIES, ExpertConfig, PlannerConfig, default_planner_config)
from navlab.sim.env import COLLISION, FALL, INVALID_ACTION, SUCCESS, TIMEOUT, NavEnv, make_env
from navlab.sim.errors import PlannerError, PolicyError
from navlab.sim.forest import Episode, episode_from_np, sample_episode_np
from navlab.sim.sweep import COMPOSITE_WEIGHTS, EVAL_SEED, SWEEP_CACHE_ENV, EvalConfig, composite, eval_env_config, eval_hash, validate

@dataclasses.dataclass
class EvalResult:
    """per_density: {density: {success, collision, timeout, fall, invalid_action (rates in [0, 1]),
    mean_time_to_goal_s, path_length_ratio (policy / expert's planned path, successes only),
    episodes}}; composite in percent; hashes for provenance; outcomes [D, N] raw codes."""

    per_density: dict[float, dict[str, float]]
    composite: float
    eval_hash: str
    forests_hash: str
    rejected_unsolvable: dict[float, int]
    wall_s: float
    outcomes: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {
            "per_density": {str(k): v for k, v in self.per_density.items()},
            "composite": self.composite,
            "eval_hash": self.eval_hash,
            "forests_hash": self.forests_hash,
            "rejected_unsolvable": {str(k): v for k, v in self.rejected_unsolvable.items()},
            "wall_s": self.wall_s,
        }

    def rates(self, *names: str) -> dict[str, dict[str, float]]:
        """{name: {density as a string: that per-density figure}} for each name (a JSON record's shape)."""
        return {n: {str(d): float(v[n]) for d, v in self.per_density.items()} for n in names}


@functools.lru_cache(maxsize=4)
def evaluation_set(ec: EvalConfig | None = None) -> dict[str, Any]:
    """The fixed evaluation episodes: {'episodes': Episode batched [D*N], 'density': [D*N],
    'expert_length': [D*N] planned path lengths (m), 'rejected': {density: n}, 'hash': str}."""
    ec = validate(ec or EvalConfig())
    cached = _cache_path(ec)
    arrays = _load_cached(cached) if cached else None
    if arrays is None:
        arrays = _build_set(ec)
        if cached:
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez(tmp, **arrays)
            os.replace(tmp, cached)
    episodes = {k: v for k, v in arrays.items() if k not in _SET_META}
    return {"episodes": episode_from_np(episodes), "density": arrays["density"],
            "expert_length": arrays["expert_length"],
            "rejected": {float(d): int(n) for d, n in zip(ec.densities, arrays["rejected"])},
            "hash": _forests_digest(episodes), "config": eval_env_config(ec)}


_SET_META = ("density", "expert_length", "rejected", "digest")


def _forests_digest(episodes: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(episodes):
        h.update(k.encode() + np.ascontiguousarray(episodes[k]).tobytes())
    return h.hexdigest()


def _cache_path(ec: EvalConfig) -> Path | None:
    folder = os.environ.get(SWEEP_CACHE_ENV)
    return Path(folder) / f"evaluation-set-{eval_hash(ec)}.npz" if folder else None


def _load_cached(path: Path) -> dict[str, np.ndarray] | None:
    """The cached arrays, or None when absent or not what was written (then the set is rebuilt)."""
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None
    episodes = {k: v for k, v in arrays.items() if k not in _SET_META}
    if "digest" not in arrays or str(arrays["digest"]) != _forests_digest(episodes):
        return None
    return arrays


def _build_set(ec: EvalConfig) -> dict[str, np.ndarray]:
    cfg = eval_env_config(ec)
    pcfg = default_planner_config()
    plan_len = jax.jit(jax.vmap(lambda t, s, g: planner.path_length(planner.wavefront(t, g, cfg, pcfg), s, g, cfg, pcfg)))
    chosen, dens, lengths, rejected = [], [], [], []
    for i, d in enumerate(ec.densities):
        rng = np.random.Generator(np.random.PCG64([ec.seed, i, int(round(d * 1e6))]))
        n_cand = ec.episodes + max(4, ec.episodes // 4)
        cands = [sample_episode_np(rng, d, cfg) for _ in range(n_cand)]
        stack = {k: np.stack([c[k] for c in cands]) for k in cands[0]}
        ln = np.asarray(plan_len(jnp.asarray(stack["trees"]), jnp.asarray(stack["start"]), jnp.asarray(stack["goal"])))
        ok = np.flatnonzero(np.isfinite(ln))
        if len(ok) < ec.episodes:
            raise PlannerError(f"only {len(ok)} of {n_cand} candidate episodes at density {d} are solvable; "
                               f"lower the density or the episode count {ec.episodes}")
        keep = ok[: ec.episodes]
        rejected.append(int(np.sum(~np.isfinite(ln[: keep[-1] + 1]))))
        chosen.append({k: v[keep] for k, v in stack.items()})
        dens.append(np.full(ec.episodes, d, np.float32))
        lengths.append(ln[keep])
    episodes = {k: np.concatenate([c[k] for c in chosen]) for k in chosen[0]}
    return episodes | {"density": np.concatenate(dens), "expert_length": np.concatenate(lengths).astype(np.float32),
                       "rejected": np.asarray(rejected, np.int64), "digest": np.asarray(_forests_digest(episodes))}


def forests_hash(ec: EvalConfig | None = None) -> str:
    return evaluation_set(ec)["hash"]


def _check_policy(policy_fn: Callable, params: Any, obs_size: int, init_carry: Any) -> None:
    obs = jax.ShapeDtypeStruct((obs_size,), jnp.float32)
    try:
        if init_carry is None:
            out = jax.eval_shape(policy_fn, params, obs)
        else:
            out = jax.eval_shape(policy_fn, params, obs, init_carry)
            if not (isinstance(out, tuple) and len(out) == 2):
                raise PolicyError(f"a recurrent policy must return (command, carry); it returned {out!r}")
            out = out[0]
    except PolicyError:
        raise
    except Exception as e:  # the policy could not even be traced on one observation
        raise PolicyError(f"policy_fn(params, obs[{obs_size}]{', carry' if init_carry is not None else ''}) "
                          f"failed to trace: {type(e).__name__}: {e}") from e
    shape = getattr(out, "shape", None)
    if shape != (3,):
        raise PolicyError(f"policy_fn must map one observation [{obs_size}] to a command [3] "
                          f"(vx, vy, vyaw); it returned shape {shape} ({out!r})")
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise PolicyError(f"policy_fn must return floats; it returned dtype {out.dtype}")


def _step_batch(env: NavEnv, act: Callable, c):
    s, carry, k = c
    cmd, carry = jax.vmap(act)(s, carry)
    return jax.vmap(env.step_frozen)(s, cmd), carry, k + 1


def rollout(env: NavEnv, episodes: Episode, act: Callable, carry0: Any = None, max_steps: int | None = None):
    """Run whole episodes (batched Episode [B]) to their end in one traced program (jit it).
    ``act(state, carry) -> (cmd, carry)`` for ONE env. Returns the final batched State (outcome, t,
    path_length per episode). `run_episodes` gives the same result at a fraction of the cost."""
    max_steps = max_steps or env.config.episode_steps
    s0, c0 = _reset(env, episodes, carry0)
    s, _, _ = jax.lax.while_loop(lambda c: (~jnp.all(c[0].done)) & (c[2] < max_steps),
                                 functools.partial(_step_batch, env, act), (s0, c0, 0))
    return s


def _reset(env: NavEnv, episodes: Episode, carry0: Any):
    b = episodes.start.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    return jax.vmap(env.reset_to)(episodes, keys), jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)), carry0)


# Episodes of one sweep end at very different times (a success in 4 s, a timeout after 60 s), and a
# batched program steps every row until the last ends: ~3/4 of its work is on finished episodes.
# `run_episodes` therefore moves the live rows into a batch a quarter the size whenever they fit,
# down to _MIN_BATCH rows. Rows are independent (vmap), so each episode's trajectory is the same.
_SHRINK, _MIN_BATCH = 4, 16


def _batch_ladder(b: int) -> list[int]:
    sizes = [b]
    while sizes[-1] > _MIN_BATCH:
        sizes.append(max(_MIN_BATCH, -(-sizes[-1] // _SHRINK)))
    return sizes


@functools.lru_cache(maxsize=16)
def _episode_runner(env: NavEnv, act: Callable, max_steps: int):
    """Jitted (reset, advance, take, put) for `run_episodes`; each traces once per batch size."""
    def advance(p, s, c, k, floor):
        # Step until every episode ended, the step limit, or the live rows fit the next batch size.
        def cond(x):
            return (jnp.sum(~x[0].done) > floor) & (x[2] < max_steps)
        return jax.lax.while_loop(cond, functools.partial(_step_batch, env, functools.partial(act, p)), (s, c, k))

    take = jax.jit(lambda tree, idx: jax.tree_util.tree_map(lambda x: x[idx], tree))
    put = jax.jit(lambda full, idx, part: jax.tree_util.tree_map(lambda f, x: f.at[idx].set(x), full, part))
    return jax.jit(functools.partial(_reset, env)), jax.jit(advance), take, put


def run_episodes(env: NavEnv, episodes: Episode, act: Callable, params: Any, carry0: Any = None,
                 max_steps: int | None = None):
    """`rollout` of ``act(params, state, carry) -> (cmd, carry)``, compacting live episodes into smaller
    batches as the others end (host-driven). Returns the final batched State in the episodes' order."""
    max_steps = max_steps or env.config.episode_steps
    reset, advance, take, put = _episode_runner(env, act, max_steps)
    s, c = reset(episodes, carry0)
    final, rows, k = s, np.arange(episodes.start.shape[0]), jnp.int32(0)
    ladder = _batch_ladder(len(rows))
    for i, size in enumerate(ladder):
        floor = ladder[i + 1] if i + 1 < len(ladder) else 0
        s, c, k = advance(params, s, c, k, jnp.int32(floor))
        final = put(final, jnp.asarray(rows), s)
        live = np.flatnonzero(~np.asarray(s.done))
        if live.size == 0 or int(k) >= max_steps or floor == 0:
            break
        # Pad with copies of a live row: a copy evolves exactly as its original and is written back alike.
        pick = np.concatenate([live, np.full(ladder[i + 1] - live.size, live[0])])
        s, c, rows = take(s, jnp.asarray(pick)), take(c, jnp.asarray(pick)), rows[pick]
    return final


def _summarise(final, es: dict, ec: EvalConfig, t0: float) -> EvalResult:
    out = np.asarray(final.outcome).reshape(len(ec.densities), ec.episodes)
    steps = np.asarray(final.t).reshape(out.shape)
    plen = np.asarray(final.path_length).reshape(out.shape)
    ref = es["expert_length"].reshape(out.shape)
    dt = es["config"].ctrl_dt
    per = {}
    for i, d in enumerate(ec.densities):
        o, ok = out[i], out[i] == SUCCESS
        per[d] = {
            "success": float(np.mean(ok)), "collision": float(np.mean(o == COLLISION)),
            "timeout": float(np.mean(o == TIMEOUT)), "fall": float(np.mean(o == FALL)),
            "invalid_action": float(np.mean(o == INVALID_ACTION)),
            "mean_time_to_goal_s": float(np.mean(steps[i][ok]) * dt) if ok.any() else math.nan,
            "path_length_ratio": float(np.mean(plen[i][ok] / ref[i][ok])) if ok.any() else math.nan,
            "episodes": int(ec.episodes),
        }
    comp = composite({d: per[d]["success"] for d in per}) if set(COMPOSITE_WEIGHTS) <= set(per) else math.nan
    return EvalResult(per_density=per, composite=comp, eval_hash=eval_hash(ec), forests_hash=es["hash"],
                      rejected_unsolvable=es["rejected"], wall_s=time.time() - t0, outcomes=out)


_ACTS: dict = {}


@functools.lru_cache(maxsize=8)
def _sweep_env(config: Any, body_config: Any) -> NavEnv:
    """One env per environment config, so repeated evaluations — the search and the report sweep of
    one job too (their forests differ, not their shapes) — reuse `_episode_runner`'s compiled programs."""
    return make_env(config, body_config=body_config)


def evaluate(policy_fn: Callable, params: Any, *, episodes: int = 100,
             densities: tuple[float, ...] = EVAL_DENSITIES, init_carry: Any = None,
             body: str = "kinematic", body_config: Any = None, seed: int = EVAL_SEED) -> EvalResult:
    """Evaluate ``policy_fn`` with ``params`` on the fixed sweep (see module docstring).
    ``body_config``: the body's config (e.g. ``Go1Config(policy_path=...)``; default its default).
    ``seed``: the forests' seed; another seed is a second, held-out evaluation set (same densities)."""
    t0 = time.time()
    ec = validate(EvalConfig(densities=tuple(densities), episodes=episodes, body=body, seed=seed))
    es = evaluation_set(ec)
    env = _sweep_env(es["config"], body_config)
    _check_policy(policy_fn, params, env.observation_size, init_carry)
    key = (policy_fn, init_carry is None)
    if key not in _ACTS:  # one act per policy, so `_episode_runner`'s compiled programs are reused
        if init_carry is None:
            _ACTS[key] = lambda p, s, c: (policy_fn(p, s.obs), c)
        else:
            _ACTS[key] = lambda p, s, c: policy_fn(p, s.obs, c)
    final = run_episodes(env, es["episodes"], _ACTS[key], params, init_carry)
    return _summarise(final, es, ec, t0)


def evaluate_expert(expert_config: ExpertConfig | None = None, *, episodes: int = 100,
                    densities: tuple[float, ...] = EVAL_DENSITIES,
                    planner_config: PlannerConfig | None = None, body: str = "kinematic",
                    body_config: Any = None, seed: int = EVAL_SEED) -> EvalResult:
    """Run the privileged expert on the same fixed evaluation episodes (driving ``body``)."""
    from navlab.sim.expert import make_expert

    t0 = time.time()
    ec = validate(EvalConfig(densities=tuple(densities), episodes=episodes, body=body, seed=seed))
    es = evaluation_set(ec)
    env = make_env(es["config"], privileged=True, planner_config=planner_config, body_config=body_config)
    act_e = make_expert(env, expert_config)
    final = run_episodes(env, es["episodes"], lambda _, s, c: (act_e(s), c), None)
    return _summarise(final, es, ec, t0)

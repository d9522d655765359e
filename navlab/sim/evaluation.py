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
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim import planner
from navlab.sim.config import (EVAL_DENSITIES, ExpertConfig, PlannerConfig, default_planner_config)
from navlab.sim.env import COLLISION, FALL, INVALID_ACTION, SUCCESS, TIMEOUT, NavEnv, make_env
from navlab.sim.errors import PlannerError, PolicyError
from navlab.sim.forest import Episode, episode_from_np, sample_episode_np
from navlab.sim.sweep import COMPOSITE_WEIGHTS, EvalConfig, composite, eval_env_config, eval_hash, validate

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


@functools.lru_cache(maxsize=4)
def evaluation_set(ec: EvalConfig | None = None) -> dict[str, Any]:
    """The fixed evaluation episodes: {'episodes': Episode batched [D*N], 'density': [D*N],
    'expert_length': [D*N] planned path lengths (m), 'rejected': {density: n}, 'hash': str}."""
    ec = validate(ec or EvalConfig())
    cfg = eval_env_config(ec)
    pcfg = default_planner_config()
    plan_len = jax.jit(jax.vmap(lambda t, s, g: planner.path_length(planner.wavefront(t, g, cfg, pcfg), s, g, cfg, pcfg)))
    chosen, dens, lengths, rejected = [], [], [], {}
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
        rejected[d] = int(np.sum(~np.isfinite(ln[: keep[-1] + 1])))
        chosen.append({k: v[keep] for k, v in stack.items()})
        dens.append(np.full(ec.episodes, d, np.float32))
        lengths.append(ln[keep])
    allnp = {k: np.concatenate([c[k] for c in chosen]) for k in chosen[0]}
    h = hashlib.sha256()
    for k in sorted(allnp):
        h.update(k.encode() + np.ascontiguousarray(allnp[k]).tobytes())
    return {"episodes": episode_from_np(allnp), "density": np.concatenate(dens),
            "expert_length": np.concatenate(lengths).astype(np.float32), "rejected": rejected,
            "hash": h.hexdigest(), "config": cfg}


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


def rollout(env: NavEnv, episodes: Episode, act: Callable, carry0: Any = None, max_steps: int | None = None):
    """Run whole episodes (batched Episode [B]) to their end. ``act(state, carry) -> (cmd, carry)``
    for ONE env. Returns the final batched State (outcome, t, path_length per episode)."""
    max_steps = max_steps or env.config.episode_steps
    b = episodes.start.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    s0 = jax.vmap(env.reset_to)(episodes, keys)
    c0 = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)), carry0)

    def body(c):
        s, carry, k = c
        cmd, carry = jax.vmap(act)(s, carry)
        return jax.vmap(env.step_frozen)(s, cmd), carry, k + 1

    s, _, _ = jax.lax.while_loop(lambda c: (~jnp.all(c[0].done)) & (c[2] < max_steps), body, (s0, c0, 0))
    return s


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


_COMPILED: dict = {}


def evaluate(policy_fn: Callable, params: Any, *, episodes: int = 100,
             densities: tuple[float, ...] = EVAL_DENSITIES, init_carry: Any = None,
             body: str = "kinematic", body_config: Any = None) -> EvalResult:
    """Evaluate ``policy_fn`` with ``params`` on the fixed sweep (see module docstring).
    ``body_config``: the body's config (e.g. ``Go1Config(policy_path=...)``; default its default)."""
    t0 = time.time()
    ec = validate(EvalConfig(densities=tuple(densities), episodes=episodes, body=body))
    es = evaluation_set(ec)
    env = make_env(es["config"], body_config=body_config)
    _check_policy(policy_fn, params, env.observation_size, init_carry)
    key = (policy_fn, ec, init_carry is None, body_config)
    if key not in _COMPILED:
        if init_carry is None:
            act = lambda p, s, c: (policy_fn(p, s.obs), c)
        else:
            act = lambda p, s, c: policy_fn(p, s.obs, c)
        _COMPILED[key] = jax.jit(lambda p, eps, c0: rollout(env, eps, functools.partial(act, p), c0))
    final = _COMPILED[key](params, es["episodes"], init_carry)
    return _summarise(final, es, ec, t0)


def evaluate_expert(expert_config: ExpertConfig | None = None, *, episodes: int = 100,
                    densities: tuple[float, ...] = EVAL_DENSITIES,
                    planner_config: PlannerConfig | None = None, body: str = "kinematic",
                    body_config: Any = None) -> EvalResult:
    """Run the privileged expert on the same fixed evaluation episodes (driving ``body``)."""
    from navlab.sim.expert import make_expert

    t0 = time.time()
    ec = validate(EvalConfig(densities=tuple(densities), episodes=episodes, body=body))
    es = evaluation_set(ec)
    env = make_env(es["config"], privileged=True, planner_config=planner_config, body_config=body_config)
    act_e = make_expert(env, expert_config)
    final = jax.jit(lambda eps: rollout(env, eps, lambda s, c: (act_e(s), c)))(es["episodes"])
    return _summarise(final, es, ec, t0)

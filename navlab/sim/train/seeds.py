"""Several training seeds as ONE program: :func:`fit_seeds`, the multi-seed twin of :func:`fit`.

S seeds of one :class:`~navlab.sim.train.common.Trainer` train side by side: the trainer's
``train_chunk`` is ``jax.vmap``-ed over the seeds' stacked states and keys (the dataset, or the
online trainer's env parameters, is shared, not copied), :func:`fit`'s host loop
(:func:`~navlab.sim.train.common.host_loop`) drives every seed, and each
seed stops early on its own held-out loss. A stopped seed is frozen by a mask (``jnp.where`` on a
per-seed ``active`` flag) while the others go on; the loop ends when every seed has stopped or
finished. So a seed's result equals ``fit(trainer, key_i)`` within float tolerance (vmap reorders
some reductions): the same keys (state from ``fold_in(key, INIT_FOLD)``, chunk c from
``fold_in(key, c)``), the same stop step, the same best state.

Why: on an accelerator one seed of BC, IQL or PPO leaves most of the card idle (launch- or
latency-bound), so three seeds in one program cost about one seed's wall-clock.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.train.common import (INIT_FOLD, ProgressCallback, SeedRun, Trainer, TrainResult,
                                     host_loop)

def stack_keys(keys: Sequence[jax.Array] | jax.Array) -> jax.Array:
    """Seeds' PRNG keys stacked on a leading axis [S, ...] (a list of keys or an already stacked array)."""
    stacked = jnp.stack(list(keys)) if not isinstance(keys, jax.Array) else keys
    if stacked.ndim < 2 or stacked.shape[0] < 1:
        raise ValueError(f"fit_seeds needs one PRNG key per seed stacked on axis 0, got shape {stacked.shape}; "
                         "pass e.g. [jax.random.PRNGKey(s) for s in (1, 2, 3)]")
    return stacked


def _select(mask: jax.Array, new: Any, old: Any) -> Any:
    """Per seed (leading axis), ``new`` where ``mask`` else ``old``."""
    return jax.tree_util.tree_map(
        lambda n, o: jnp.where(mask.reshape(mask.shape + (1,) * (n.ndim - 1)), n, o), new, old)


def _seed(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _all_finite(metrics: dict) -> jax.Array:
    """[S] bool: every metric of the seed's chunk is finite."""
    flags = [jnp.all(jnp.isfinite(v.reshape(v.shape[0], -1)), axis=-1) for v in metrics.values()]
    return jnp.stack(flags).all(axis=0)


def make_seeds_chunk(trainer: Trainer):
    """The jitted one-chunk step of S seeds:
    ``chunk(states, keys [S], c, active [S], data) -> (states, metrics {name: [S, K]}, finite [S])``.

    Seeds not ``active``, and seeds whose chunk produced a non-finite metric, keep their old state.
    """
    batched = jax.vmap(trainer.train_chunk, in_axes=(0, 0, None))

    @jax.jit
    def chunk(states, keys, c, active, data):
        ck = jax.vmap(lambda k: jax.random.fold_in(k, c))(keys)
        new, metrics = batched(states, ck, data)
        finite = _all_finite(metrics)
        return _select(active & finite, new, states), metrics, finite

    return chunk


class _Stacked:
    """``fit_seeds``' lanes for :func:`~navlab.sim.train.common.host_loop`: the seeds' states stacked on
    axis 0, one vmapped chunk for all of them; a stopped seed is frozen by the mask."""

    def __init__(self, trainer: Trainer, keys: jax.Array, states: Any):
        self.trainer, self.keys, self.states, self.best = trainer, keys, states, states
        self.chunk = make_seeds_chunk(trainer)
        self.evaluate = (jax.jit(jax.vmap(trainer.evaluate, in_axes=(0, None)))
                         if trainer.evaluate is not None else None)
        self.select = jax.jit(_select)

    def advance(self, chunk: int, active: np.ndarray) -> tuple[list[dict], np.ndarray]:
        self.states, metrics, finite = self.chunk(self.states, self.keys, chunk, jnp.asarray(active), self.trainer.data)
        metrics, finite = jax.device_get(metrics), np.asarray(jax.device_get(finite))
        return [{k: v[i] for k, v in metrics.items()} for i in range(len(active))], finite

    def val_losses(self) -> np.ndarray:
        return np.asarray(jax.device_get(self.evaluate(self.states, self.trainer.eval_data))["val_loss"], dtype=float)

    def keep_best(self, improved: np.ndarray) -> None:
        self.best = self.select(jnp.asarray(improved), self.states, self.best)


def fit_seeds(trainer: Trainer, keys: Sequence[jax.Array] | jax.Array, *,
              progress: ProgressCallback | None = None) -> list[TrainResult]:
    """Train one seed per key as one program; returns one :class:`TrainResult` per key, in order.

    Per seed the result is that of ``fit(trainer, key_i)`` (no checkpoint): same steps, stop reason,
    best step, best held-out loss, history and params within float tolerance. Differences from
    :func:`fit`: no checkpoints or resume; a seed whose loss turns non-finite stops alone with
    ``stop_reason "non_finite"`` and keeps its last good state (``fit`` raises instead, which would
    kill its sibling seeds); ``wall_s`` is the whole program's (shared by the seeds).

    progress(report) is called once per chunk with a :class:`ProgressReport` over the seeds still
    training (``loss`` / ``val_loss`` their mean, ``best_val_loss`` the best of any seed,
    ``samples_per_s`` all seeds' samples, ``metrics["seeds_active"]``, ``metrics["loss/seed<i>"]``);
    returning True stops every seed still active ("cancelled").

    Memory: S × the trainer's state (params, optimiser, and for PPO the S × num_envs environments) ×
    3 (current, best and the chunk's output) + S × one chunk's minibatches (or rollout) at a time; the
    dataset is shared. Compute is S × one seed's for as long as any seed is active (a stopped seed's
    lanes still run, masked).
    """
    trainer.loop.validate()
    keys = stack_keys(keys)
    n_seeds = int(keys.shape[0])
    states = jax.jit(jax.vmap(lambda k: trainer.init(jax.random.fold_in(k, INIT_FOLD))))(keys)
    lanes = _Stacked(trainer, keys, states)
    runs = [SeedRun() for _ in range(n_seeds)]
    t0 = time.perf_counter()
    host_loop(trainer, lanes, runs, progress=progress, per_seed_report=True)
    wall = time.perf_counter() - t0
    results = []
    for i, r in enumerate(runs):
        best_i = _seed(lanes.best, i)
        results.append(TrainResult(state=best_i, last_state=_seed(lanes.states, i), params=trainer.policy_params(best_i),
                                   stop_reason=r.stop_reason, steps=r.steps, best_step=r.best_step,
                                   best_val_loss=r.best_val, history=r.history, wall_s=wall, checkpoint=None))
    return results

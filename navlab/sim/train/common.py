"""What every navlab trainer shares: state dataclasses, optimiser, datasets, and the host loop.

A trainer module (``bc``, ``trajectory``, ``iql``; later ``ppo``, ``dagger``) provides

- ``default_config() -> Config`` (a frozen dataclass, never mutated; ``dataclasses.replace`` it),
- ``make_trainer(config, data) -> Trainer``: pure functions ``init(key) -> state`` and a jitted
  ``train_chunk(state, key) -> (state, metrics)`` that runs ``steps_per_chunk`` updates in one
  ``lax.scan`` (so the accelerator is not starved by launches), plus ``evaluate(state)`` on the
  held-out split and the policy the state defines,
- ``make_train(config, data) -> train(key) -> (state, metrics)``: the whole run as nested
  ``lax.scan`` s, no host in the loop (PureJaxRL style; ``jax.vmap`` over keys for seeds).

:func:`fit` drives a ``Trainer`` from the host: it calls ``train_chunk`` repeatedly, reports
progress (steps, loss, rate, ETA) to a callback, stops early on the held-out loss, stops on a
non-finite loss keeping the last good state, and writes / resumes checkpoints so that a resumed run
is bit-identical to an uninterrupted one (the key of chunk c is ``fold_in(key, c)``). Its loop is
:func:`host_loop`, which ``seeds.fit_seeds`` runs too (S seeds as one vmapped program).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax

from navlab.sim.checkpoints import load_checkpoint, save_checkpoint
from navlab.sim.errors import ConfigError, DatasetError, NonFiniteLossError
from navlab.sim.struct import pytree_dataclass

# --------------------------------------------------------------------------- pytree dataclasses


@pytree_dataclass
class TrainingState:
    """Loop carry of a single-network trainer (BC, trajectory).

    params: {"net": network params, "obs_norm": {"mean" [75], "std" [75]}}; opt_state: optax
    state of params["net"]; step: int32 [] updates done.
    """

    params: Any
    opt_state: Any
    step: jax.Array


# --------------------------------------------------------------------------- optimiser


def check_optim(learning_rate: float, warmup_steps: int, total_steps: int, min_lr_ratio: float,
                grad_clip: float | None) -> None:
    """Raise :class:`ConfigError` on an out-of-range optimiser hyperparameter."""
    if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate)) or learning_rate <= 0:
        raise ConfigError(f"learning_rate {learning_rate!r} must be a positive finite number "
                          f"(paper: 1e-3 PIL control, 5e-3 PIL trajectory, 3e-4 IQL)")
    if int(total_steps) <= 0:
        raise ConfigError(f"total_steps {total_steps!r} must be a positive int")
    if not 0 <= int(warmup_steps) < int(total_steps):
        raise ConfigError(f"warmup_steps {warmup_steps!r} must be in [0, total_steps={total_steps})")
    if not 0.0 <= min_lr_ratio <= 1.0:
        raise ConfigError(f"min_lr_ratio {min_lr_ratio!r} must be in [0, 1]")
    if grad_clip is not None and not grad_clip > 0:
        raise ConfigError(f"grad_clip {grad_clip!r} must be positive or None")


def make_schedule(learning_rate: float, warmup_steps: int, total_steps: int,
                  min_lr_ratio: float = 0.0) -> optax.Schedule:
    """Linear warmup 0 → lr over ``warmup_steps``, then cosine decay to ``min_lr_ratio · lr``."""
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0, peak_value=learning_rate, warmup_steps=int(warmup_steps),
        decay_steps=int(total_steps), end_value=learning_rate * min_lr_ratio)


def make_optimizer(learning_rate: float, warmup_steps: int, total_steps: int,
                   min_lr_ratio: float = 0.0, grad_clip: float | None = None) -> optax.GradientTransformation:
    """Adam with warmup + cosine decay (validated), optionally after global-norm gradient clipping."""
    check_optim(learning_rate, warmup_steps, total_steps, min_lr_ratio, grad_clip)
    adam = optax.adam(make_schedule(learning_rate, warmup_steps, total_steps, min_lr_ratio))
    return optax.chain(optax.clip_by_global_norm(grad_clip), adam) if grad_clip else adam


def minibatch_epochs(loss_fn: Callable, optimizer: optax.GradientTransformation, params: Any, opt_state: Any,
                     data: Mapping[str, jax.Array], *, epochs: int, num_minibatches: int, key: jax.Array):
    """``epochs`` passes over ``data`` ({name: [n, ...]}) in freshly shuffled minibatches, one
    optimizer step per minibatch (PPO's update). ``loss_fn(params, minibatch) -> (loss, metrics)``.
    Returns (params, opt_state, metrics {"loss", ...: [epochs, num_minibatches]})."""
    n = next(iter(data.values())).shape[0]
    mb_size = n // num_minibatches

    def minibatch_step(carry, mb):
        p, opt = carry
        (loss, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, mb)
        upd, opt = optimizer.update(grads, opt, p)
        return (optax.apply_updates(p, upd), opt), {"loss": loss, **m}

    def epoch(carry, k):
        perm = jax.random.permutation(k, n)
        mbs = {kk: v[perm].reshape(num_minibatches, mb_size, *v.shape[1:]) for kk, v in data.items()}
        return jax.lax.scan(minibatch_step, carry, mbs)

    (params, opt_state), metrics = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, epochs))
    return params, opt_state, metrics


# --------------------------------------------------------------------------- loop hyperparameters


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Host-loop knobs shared by all trainers."""

    total_steps: int = 600_000
    steps_per_chunk: int = 1_000
    patience: int = 20
    min_delta: float = 0.0
    checkpoint_every_chunks: int = 10
    scan_unroll: int = 1

    def validate(self) -> "LoopConfig":
        """Raise :class:`ConfigError` on an out-of-range value; return self."""
        if self.total_steps <= 0:
            raise ConfigError(f"total_steps {self.total_steps!r} must be a positive int")
        if not 0 < self.steps_per_chunk:
            raise ConfigError(f"steps_per_chunk {self.steps_per_chunk!r} must be a positive int")
        if self.patience < 1:
            raise ConfigError(f"patience {self.patience!r} must be ≥ 1 evaluation")
        if self.scan_unroll < 1:
            raise ConfigError(f"scan_unroll {self.scan_unroll!r} must be ≥ 1")
        if self.checkpoint_every_chunks < 1:
            raise ConfigError(f"checkpoint_every_chunks {self.checkpoint_every_chunks!r} must be ≥ 1")
        return self

    @property
    def n_chunks(self) -> int:
        """Chunks in a full run (total_steps rounded up to whole chunks)."""
        return -(-self.total_steps // self.steps_per_chunk)


# --------------------------------------------------------------------------- datasets

Dataset = Mapping[str, Any]


def validate_dataset(data: Dataset, required: dict[str, tuple], *, name: str = "dataset") -> int:
    """Check keys, trailing shapes, float dtypes and finiteness; return the number of rows N.

    ``required`` maps key -> trailing shape after N (``()`` for [N], ``(75,)`` for [N, 75]).
    """
    if not isinstance(data, Mapping):
        raise DatasetError(f"{name} must be a mapping of arrays, got {type(data).__name__}")
    missing = [k for k in required if k not in data]
    if missing:
        raise DatasetError(f"{name} lacks key(s) {missing}; it has {sorted(data)}; required: "
                           + ", ".join(f"{k} [N{''.join(f', {d}' for d in s)}]" for k, s in required.items()))
    n = None
    for key, trailing in required.items():
        arr = data[key]
        shape = tuple(np.shape(arr))
        if shape[1:] != tuple(trailing) or len(shape) != 1 + len(trailing):
            raise DatasetError(f"{name}[{key!r}] has shape {list(shape)}; expected [N"
                               + "".join(f", {d}" for d in trailing) + "]"
                               + (" (the observation has 75 values: goal 2 + LiDAR 64 + history 9)"
                                  if key in ("obs", "next_obs") else ""))
        if n is None:
            n = shape[0]
        elif shape[0] != n:
            raise DatasetError(f"{name}[{key!r}] has {shape[0]} rows but {name}[{list(required)[0]!r}] "
                               f"has {n}; all arrays need the same N")
        dtype = np.asarray(arr[:0]).dtype if hasattr(arr, "__getitem__") else np.asarray(arr).dtype
        if not (np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer)
                or np.issubdtype(dtype, np.bool_)):
            raise DatasetError(f"{name}[{key!r}] has dtype {dtype}; expected a numeric dtype (float32)")
        if not bool(jnp.all(jnp.isfinite(jnp.asarray(arr, jnp.float32)))):
            raise DatasetError(f"{name}[{key!r}] contains NaN or infinite values; clean the data first")
    if not n:
        raise DatasetError(f"{name} is empty (N = 0); a trainer needs at least one row")
    return int(n)


def to_device(data: Dataset, keys: list[str]) -> dict[str, jax.Array]:
    """Selected keys as float32 device arrays."""
    return {k: jnp.asarray(data[k], jnp.float32) for k in keys}


def split_dataset(data: dict[str, jax.Array], val_fraction: float) -> tuple[dict, dict | None]:
    """Split rows into (train, held-out): the held-out part is the last ``val_fraction`` of rows.

    A tail split keeps whole episodes out of training when rows are stored episode by episode, so
    the held-out loss measures generalisation rather than interpolation between neighbours.
    """
    n = int(next(iter(data.values())).shape[0])
    n_val = int(round(n * val_fraction))
    if n_val == 0:
        return data, None
    return ({k: v[: n - n_val] for k, v in data.items()}, {k: v[n - n_val:] for k, v in data.items()})


def sample_batch(data: dict[str, jax.Array], key: jax.Array, batch_size: int) -> dict[str, jax.Array]:
    """Rows drawn uniformly with replacement: {k: [batch_size, ...]}."""
    n = next(iter(data.values())).shape[0]
    idx = jax.random.randint(key, (batch_size,), 0, n)
    return {k: v[idx] for k, v in data.items()}


def batched_mean(fn: Callable[[dict], jax.Array], data: dict[str, jax.Array], batch: int) -> jax.Array:
    """Mean of a per-row loss function ``fn(rows) -> [b]`` over all rows, ``batch`` rows at a time."""
    n = int(next(iter(data.values())).shape[0])
    n_full = n // batch
    total = jnp.zeros((), jnp.float32)
    if n_full:
        stacked = {k: v[: n_full * batch].reshape(n_full, batch, *v.shape[1:]) for k, v in data.items()}
        total = jnp.sum(jax.lax.map(lambda rows: jnp.sum(fn(rows)), stacked))
    if n - n_full * batch:
        total = total + jnp.sum(fn({k: v[n_full * batch:] for k, v in data.items()}))
    return total / n


def check_batch(batch_size: int, n_rows: int, what: str = "training split") -> None:
    """Raise :class:`ConfigError` unless 0 < batch_size ≤ n_rows."""
    if not 0 < int(batch_size) <= int(n_rows):
        raise ConfigError(f"batch_size {batch_size!r} must be in [1, {n_rows}] (the {what} has "
                          f"{n_rows} rows); lower batch_size or supply more data")


def train_eval_split(arrays: dict[str, jax.Array], config: Any) -> tuple[dict, dict | None]:
    """(train, held-out) rows of an offline trainer: :func:`split_dataset` by ``config.val_fraction``,
    the batch size checked against the training split, the held-out part cut to ``config.eval_max_rows``."""
    train_data, val_data = split_dataset(arrays, config.val_fraction)
    check_batch(config.batch_size, train_data["obs"].shape[0])
    if val_data is not None:
        val_data = {k: v[: config.eval_max_rows] for k, v in val_data.items()}
    return train_data, val_data


def make_evaluate(row_loss: Callable[[Any, dict], jax.Array], val_data: dict | None,
                  eval_batch: int) -> Callable[[Any, dict], dict] | None:
    """The jitted held-out evaluation ``evaluate(state, eval_data) -> {"val_loss": []}`` of a trainer:
    the mean of ``row_loss(state, rows) -> [b]`` over the held-out rows, ``eval_batch`` at a time
    (None without a held-out split, so :func:`fit` does not stop early)."""
    if val_data is None:
        return None

    @jax.jit
    def evaluate(state, vd):
        return {"val_loss": batched_mean(lambda rows: row_loss(state, rows), vd, eval_batch)}

    return evaluate


# --------------------------------------------------------------------------- trainer record & progress

INIT_FOLD = 0x7FFFFFFF  # the state is initialised from fold_in(key, INIT_FOLD); chunk c uses fold_in(key, c)



class Trainer(NamedTuple):
    """A trainer's pure pieces, consumed by :func:`fit`, :func:`make_pure_train` and the job system.

    init(key) -> state;
    train_chunk(state, key, data) -> (state, metrics {name: [K]}) — jitted, K = loop.steps_per_chunk,
    metrics must hold "loss"; data is passed as an argument (never closed over) so large datasets
    are not baked into the compiled program as constants;
    evaluate(state, eval_data) -> {"val_loss": [] , ...} (jitted) or None without a held-out split;
    policy_params(state) -> params for ``policy_fn(params, obs [B, 75]) -> command [B, 3]``.
    For an online trainer (PPO), ``data`` holds what the rollout needs (env params) or is None.
    """

    kind: str
    config: Any
    network: Any
    loop: LoopConfig
    samples_per_step: int
    init: Callable[[jax.Array], Any]
    train_chunk: Callable[[Any, jax.Array, Any], tuple[Any, dict]]
    data: Any
    evaluate: Callable[[Any, Any], dict] | None
    eval_data: Any
    policy_params: Callable[[Any], Any]
    policy_fn: Callable[[Any, jax.Array], jax.Array]


def make_pure_train(trainer: Trainer) -> Callable[[jax.Array], tuple[Any, dict]]:
    """The whole run as one jitted function ``train(key) -> (state, metrics {name: [chunks, K]})``.

    Nested ``lax.scan``: chunks outside, updates inside; no early stopping or host callbacks, so it
    can be ``jax.vmap``-ed over keys. Same keys as :func:`fit`, hence the same final state as an
    uninterrupted ``fit`` that does not stop early.
    """
    n_chunks = trainer.loop.validate().n_chunks

    @jax.jit
    def _train(key, data):
        state = trainer.init(jax.random.fold_in(key, INIT_FOLD))

        def body(s, c):
            return trainer.train_chunk(s, jax.random.fold_in(key, c), data)

        return jax.lax.scan(body, state, jnp.arange(n_chunks))

    return lambda key: _train(key, trainer.data)


@dataclasses.dataclass(frozen=True)
class ProgressReport:
    """What the host loop tells its progress callback after each chunk."""

    kind: str
    step: int
    total_steps: int
    loss: float
    val_loss: float | None
    best_val_loss: float | None
    samples_per_s: float
    elapsed_s: float
    eta_s: float
    metrics: dict


class ProgressCallback(Protocol):
    """Called after every chunk; return True to ask the run to stop (e.g. a cancelled job)."""

    def __call__(self, report: ProgressReport) -> bool | None: ...


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`fit`: the best state (by held-out loss, else the last) and the history."""

    state: Any
    last_state: Any
    params: Any
    stop_reason: str
    steps: int
    best_step: int
    best_val_loss: float | None
    history: list
    wall_s: float
    checkpoint: str | None


# --------------------------------------------------------------------------- host loop

CHECKPOINT_NAME = "last.npz"


def _finite(metrics: dict) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(v)))) for v in metrics.values())


@dataclasses.dataclass
class SeedRun:
    """One seed's loop bookkeeping in :func:`host_loop` (what :func:`fit` checkpoints and resumes)."""

    best_val: float | None = None
    best_step: int = 0
    bad: int = 0
    steps: int = 0
    stop_reason: str = "completed"
    history: list = dataclasses.field(default_factory=list)
    active: bool = True


class Lanes(Protocol):
    """The seeds' states as :func:`host_loop` drives them: ``states`` and ``best`` (one seed's state for
    :func:`fit`, stacked on a leading seed axis for ``fit_seeds``)."""

    states: Any
    best: Any

    def advance(self, chunk: int, active: np.ndarray) -> tuple[list[dict], np.ndarray]:
        """Run chunk ``chunk`` on the active seeds; a seed whose metrics are not all finite keeps its
        state. Returns (each seed's metrics {name: [K]} on the host, finite [S] bool)."""

    def val_losses(self) -> np.ndarray:
        """[S] held-out loss of every seed's current state (only called when the trainer evaluates)."""

    def keep_best(self, improved: np.ndarray) -> None:
        """``best`` := ``states`` for the seeds marked in ``improved`` [S]."""


class _OneSeed:
    """:func:`fit`'s lanes: one seed's state as the trainer makes it, no seed axis."""

    def __init__(self, trainer: Trainer, key: jax.Array, state: Any, best: Any):
        self.trainer, self.key, self.states, self.best = trainer, key, state, best

    def advance(self, chunk: int, active: np.ndarray) -> tuple[list[dict], np.ndarray]:
        t = self.trainer
        new, metrics = t.train_chunk(self.states, jax.random.fold_in(self.key, chunk), t.data)
        metrics = jax.device_get(metrics)
        finite = _finite(metrics)
        if finite:
            self.states = new
        return [metrics], np.array([finite])

    def val_losses(self) -> np.ndarray:
        return np.array([float(jax.device_get(self.trainer.evaluate(self.states, self.trainer.eval_data))["val_loss"])])

    def keep_best(self, improved: np.ndarray) -> None:
        if improved[0]:
            self.best = self.states


#: host_loop's stop reason of a seed whose loss turned non-finite (when its on_non_finite hook returns)
STOP_NON_FINITE = "non_finite"


def host_loop(trainer: Trainer, lanes: Lanes, runs: list[SeedRun], *, progress: ProgressCallback | None = None,
              chunk0: int = 0, max_chunks: int | None = None, per_seed_report: bool = False,
              on_non_finite: Callable[[int, int, dict, float | None], None] | None = None,
              after_chunk: Callable[[int, bool], None] | None = None) -> None:
    """THE host loop of :func:`fit` and ``fit_seeds``: chunks ``chunk0 …`` of every active seed until each
    has finished, early-stopped (its own held-out loss), been cancelled (progress returned True: every
    seed) or, with ``max_chunks``, been interrupted after that many chunks of this call.

    Updates ``runs`` (one per seed) and ``lanes`` in place. A seed whose chunk metrics or held-out loss
    is non-finite calls ``on_non_finite(seed, chunk, metrics, val)`` (which may raise), then stops with
    :data:`STOP_NON_FINITE` keeping its last good state. ``after_chunk(chunk, final)`` runs after each
    chunk of a single seed (``final``: it stopped or finished), for :func:`fit`'s checkpoints.
    ``per_seed_report``: the progress report's metrics are ``seeds_active`` and ``loss/seed<i>`` (else the
    single seed's metric means).
    """
    loop = trainer.loop
    t0 = time.perf_counter()
    rate_hist: list[float] = []
    for chunk in range(chunk0, loop.n_chunks):
        active = np.array([r.active for r in runs])
        if not active.any():
            break
        if max_chunks is not None and chunk - chunk0 >= max_chunks:
            for r in runs:
                if r.active:
                    r.active, r.stop_reason = False, "interrupted"
            break
        tc = time.perf_counter()
        metrics, finite = lanes.advance(chunk, active)
        dt = time.perf_counter() - tc
        step = (chunk + 1) * loop.steps_per_chunk
        for i in np.flatnonzero(active & ~finite):  # the chunk kept its last good state
            if on_non_finite is not None:
                on_non_finite(int(i), chunk, metrics[i], None)
            runs[i].active, runs[i].stop_reason = False, STOP_NON_FINITE
        ran = np.array([r.active for r in runs])  # seeds whose state advanced this chunk
        if chunk > chunk0 or loop.n_chunks - chunk0 == 1:
            rate_hist.append(loop.steps_per_chunk / max(dt, 1e-9))
        vals = lanes.val_losses() if trainer.evaluate is not None and ran.any() else None
        improved = np.zeros(len(runs), bool)
        for i in np.flatnonzero(ran):
            r = runs[i]
            r.steps = step
            val = None
            if vals is not None:
                val = float(vals[i])
                if not math.isfinite(val):
                    if on_non_finite is not None:
                        on_non_finite(int(i), chunk, metrics[i], val)
                    r.active, r.stop_reason = False, STOP_NON_FINITE
                elif r.best_val is None or val < r.best_val - loop.min_delta:
                    r.best_val, r.best_step, r.bad, improved[i] = val, step, 0, True
                else:
                    r.bad += 1
            else:
                r.best_step, improved[i] = step, True
            means = {k: float(np.mean(np.asarray(v))) for k, v in metrics[i].items()}
            # auxiliary losses stay in the run's history (and so in the train job's result): a design reads them
            r.history.append({"step": step, "loss": means["loss"], "val_loss": val,
                              **{k: v for k, v in means.items() if k.startswith("aux/")}})
        if improved.any():
            lanes.keep_best(improved)
        cancelled = False
        if progress is not None and ran.any():
            idx = np.flatnonzero(ran)
            seed_losses = {f"loss/seed{i}": runs[i].history[-1]["loss"] for i in idx}
            finite_vals = [runs[i].history[-1]["val_loss"] for i in idx if runs[i].history[-1]["val_loss"] is not None]
            bests = [r.best_val for r in runs if r.best_val is not None]
            steps_per_s = float(np.median(rate_hist)) if rate_hist else 0.0
            remaining = (loop.n_chunks - chunk - 1) * loop.steps_per_chunk
            report_metrics = ({"seeds_active": float(len(idx)), **seed_losses} if per_seed_report else
                              {k: float(np.mean(np.asarray(v))) for k, v in metrics[idx[0]].items()})
            report = ProgressReport(
                kind=trainer.kind, step=step, total_steps=loop.n_chunks * loop.steps_per_chunk,
                loss=float(np.mean(list(seed_losses.values()))),
                val_loss=float(np.mean(finite_vals)) if finite_vals else None,
                best_val_loss=min(bests) if bests else None,
                samples_per_s=steps_per_s * trainer.samples_per_step * len(idx),
                elapsed_s=time.perf_counter() - t0,
                eta_s=remaining / steps_per_s if steps_per_s else float("nan"),
                metrics=report_metrics)
            cancelled = bool(progress(report))
        for r in runs:  # a seed stopped above (non-finite) keeps its reason
            if not r.active:
                continue
            if trainer.evaluate is not None and r.bad >= loop.patience:
                r.active, r.stop_reason = False, "early_stopping"
            elif cancelled:
                r.active, r.stop_reason = False, "cancelled"
        if after_chunk is not None:
            after_chunk(chunk, not runs[0].active or chunk + 1 == loop.n_chunks)


def fit(trainer: Trainer, key: jax.Array, *, progress: ProgressCallback | None = None,
        checkpoint_dir: str | Path | None = None, resume: bool = False,
        max_chunks: int | None = None) -> TrainResult:
    """Run ``trainer`` from the host, chunk by chunk, until done, early-stopped or cancelled.

    key: the run's PRNG key (the state is initialised from ``fold_in(key, -1)``, chunk c uses
    ``fold_in(key, c)``). checkpoint_dir: where ``last.npz`` (state + best state + loop counters)
    is written every ``loop.checkpoint_every_chunks`` chunks and at the end; resume=True continues
    from it, bit-identically. max_chunks: stop after this many chunks *of this call* (used to
    simulate an interruption). A non-finite loss raises :class:`NonFiniteLossError` after writing
    the last good state (if a checkpoint_dir was given); the error carries it as ``last_good_state``.

    The loop is :func:`host_loop` with one seed; what only ``fit`` does is here: checkpoints, resume,
    and raising on a non-finite loss.
    """
    loop = trainer.loop.validate()
    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir is not None else None
    state = trainer.init(jax.random.fold_in(key, INIT_FOLD))
    best_state, run, chunk0 = state, SeedRun(), 0
    if resume:
        if ckpt_path is None or not ckpt_path.is_file():
            raise ConfigError(f"resume=True needs an existing checkpoint at {str(ckpt_path)!r}; "
                              f"pass the checkpoint_dir of the interrupted run or resume=False")
        ck = load_checkpoint(ckpt_path, {"state": state, "best": state}, kind=trainer.kind,
                             network=trainer.network, config=trainer.config)
        state, best_state = ck.state["state"], ck.state["best"]
        lp = ck.metrics["loop"]
        chunk0 = lp["chunk"]
        run = SeedRun(best_val=lp["best_val"], best_step=lp["best_step"], bad=lp["bad"], history=lp["history"])
        if lp.get("stop_reason") in ("early_stopping", "completed"):  # a cancelled run continues
            chunk0 = loop.n_chunks  # nothing left to do
            run.stop_reason = lp["stop_reason"]
    run.steps = chunk0 * loop.steps_per_chunk
    lanes = _OneSeed(trainer, key, state, best_state)
    t0 = time.perf_counter()
    last_saved = chunk0

    def save(chunk_idx: int, good_state, reason: str | None) -> None:
        if ckpt_path is None:
            return
        loop_meta = {"chunk": chunk_idx, "best_val": run.best_val, "best_step": run.best_step, "bad": run.bad,
                     "history": run.history, "stop_reason": reason}
        save_checkpoint(ckpt_path, {"state": good_state, "best": lanes.best}, kind=trainer.kind,
                        network=trainer.network, config=trainer.config, metrics={"loop": loop_meta})

    def on_non_finite(_seed: int, chunk: int, metrics: dict, val: float | None) -> None:
        step = (chunk + 1) * loop.steps_per_chunk
        if val is not None:
            raise NonFiniteLossError(f"{trainer.kind}: held-out loss became {val} at step {step}; "
                                     f"lower the learning rate and restart")
        if chunk != last_saved or ckpt_path is None or not ckpt_path.is_file():
            save(chunk, lanes.states, "non_finite")
        where = (f"the last good state (step {chunk * loop.steps_per_chunk}) was written to "
                 f"{str(ckpt_path)!r}" if ckpt_path else
                 "the last good state is attached to this error as .last_good_state")
        bad_names = sorted(k for k, v in metrics.items() if not np.all(np.isfinite(np.asarray(v))))
        err = NonFiniteLossError(
            f"{trainer.kind}: non-finite {bad_names} between steps {chunk * loop.steps_per_chunk} "
            f"and {step}; the run was stopped and {where}. Lower the learning rate "
            f"(now {getattr(trainer.config, 'learning_rate', '?')}) or check the data, then restart.")
        err.last_good_state = lanes.states
        err.step = chunk * loop.steps_per_chunk
        raise err

    def after_chunk(chunk: int, final: bool) -> None:
        nonlocal last_saved
        if final or (chunk + 1 - chunk0) % loop.checkpoint_every_chunks == 0:
            save(chunk + 1, lanes.states, run.stop_reason if final else None)
            last_saved = chunk + 1

    host_loop(trainer, lanes, [run], progress=progress, chunk0=chunk0, max_chunks=max_chunks,
              on_non_finite=on_non_finite, after_chunk=after_chunk)
    if run.stop_reason == "interrupted" and last_saved != chunk0 + max_chunks:
        save(chunk0 + max_chunks, lanes.states, None)
    return TrainResult(state=lanes.best, last_state=lanes.states, params=trainer.policy_params(lanes.best),
                       stop_reason=run.stop_reason, steps=run.steps, best_step=run.best_step,
                       best_val_loss=run.best_val, history=run.history, wall_s=time.perf_counter() - t0,
                       checkpoint=str(ckpt_path) if ckpt_path else None)


def aux_logs(result: TrainResult) -> dict[str, float]:
    """The auxiliary losses ``aux/<name>`` of a run's last chunk ({} without auxiliary modules)."""
    return {k: v for k, v in (result.history[-1] if result.history else {}).items() if k.startswith("aux/")}


PREGATHER_BYTES = 1 << 29  # pre-gather a whole chunk's minibatches when they fit in 512 MiB


def scan_updates(update: Callable[[Any, dict], tuple[Any, dict]], state: Any, data: dict[str, jax.Array],
                 key: jax.Array, steps: int, batch_size: int, unroll: int = 1) -> tuple[Any, dict]:
    """Run ``steps`` updates ``update(state, batch) -> (state, metrics)`` in one ``lax.scan``.

    Minibatches are rows drawn uniformly with replacement. When the chunk's minibatches fit in
    :data:`PREGATHER_BYTES`, all of them are drawn and gathered before the scan ([K, B, ...], one
    random draw and one gather per chunk instead of per step), else each step gathers its own.
    Returns (state, metrics {name: [K]}).
    """
    n = next(iter(data.values())).shape[0]
    row_bytes = sum(int(np.prod(v.shape[1:])) * v.dtype.itemsize for v in data.values())
    if steps * batch_size * row_bytes <= PREGATHER_BYTES:
        idx = jax.random.randint(key, (steps, batch_size), 0, n)
        batches = {k: v[idx] for k, v in data.items()}
        return jax.lax.scan(update, state, batches, unroll=unroll)

    def body(s, k):
        return update(s, sample_batch(data, jax.random.fold_in(key, k), batch_size))

    return jax.lax.scan(body, state, jnp.arange(steps), unroll=unroll)

"""Supervised (imitation) training shared by PIL control (``bc``) and PIL trajectory.

One network, one optimiser, a per-row loss; the state is a :class:`TrainingState` whose
``params`` bundle the network and the observation normaliser, so a policy_fn needs nothing else.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from navlab.sim.nets import OBS_DIM, NetworkSpec, make_network, normalize, normalizer_fit, normalizer_identity
from navlab.sim.train.common import (LoopConfig, Trainer, TrainingState, batched_mean, check_batch,
                                 make_optimizer, scan_updates, split_dataset, to_device, validate_dataset)
from navlab.sim.errors import ConfigError


def check_common(config: Any) -> None:
    """Validate the fields every supervised config has (raises :class:`ConfigError`)."""
    config.loop.validate()
    if not 0.0 <= config.val_fraction < 0.5:
        raise ConfigError(f"val_fraction {config.val_fraction!r} must be in [0, 0.5)")
    if config.eval_batch <= 0 or config.eval_max_rows <= 0:
        raise ConfigError(f"eval_batch {config.eval_batch!r} and eval_max_rows {config.eval_max_rows!r} "
                          f"must be positive")


def make_supervised_trainer(kind: str, config: Any, data: Any, *, target_key: str,
                            target_shape: tuple, spec: NetworkSpec,
                            row_loss: Callable[[jax.Array, jax.Array], jax.Array],
                            policy_fn: Callable[[Any, jax.Array], jax.Array],
                            extra_targets: dict[str, tuple] | None = None,
                            predict: Callable[[Any, jax.Array], Any] | None = None) -> Trainer:
    """Build a :class:`Trainer` that regresses ``data[target_key]`` from ``data["obs"]``.

    row_loss(prediction [b, ...], target [b, ...]) -> [b]; the training loss is its batch mean.
    ``extra_targets`` ({key: row shape}): more dataset columns the loss reads; row_loss's target is then
    the dict {target_key: ..., key: ...}. ``predict(params, obs)`` (params {"net", "obs_norm"}, raw obs)
    replaces the default prediction, the network on the normalised observation.
    """
    check_common(config)
    net = make_network(spec)
    targets = {target_key: target_shape, **(extra_targets or {})}
    validate_dataset(data, {"obs": (OBS_DIM,), **targets}, name=f"{kind} dataset")
    arrays = to_device(data, ["obs", *targets])
    train_data, val_data = split_dataset(arrays, config.val_fraction)
    check_batch(config.batch_size, train_data["obs"].shape[0])
    if val_data is not None:
        val_data = {k: v[: config.eval_max_rows] for k, v in val_data.items()}
    optimizer = make_optimizer(config.learning_rate, config.warmup_steps, config.loop.total_steps,
                               config.min_lr_ratio, config.grad_clip)
    obs_norm = normalizer_fit(train_data["obs"]) if config.normalize_obs else normalizer_identity()

    def target_of(rows):
        return {k: rows[k] for k in targets} if extra_targets else rows[target_key]

    if predict is None:
        def predict(params, obs):
            return net.apply(params["net"], normalize(params["obs_norm"], obs))

    def init(key: jax.Array) -> TrainingState:
        params = {"net": net.init(key), "obs_norm": obs_norm}
        return TrainingState(params=params, opt_state=optimizer.init(params["net"]),
                             step=jnp.zeros((), jnp.int32))

    def loss_fn(net_params, norm, batch):
        pred = predict({"net": net_params, "obs_norm": norm}, batch["obs"])
        return jnp.mean(row_loss(pred, target_of(batch)))

    def update(state: TrainingState, batch: dict) -> tuple[TrainingState, dict]:
        # 1. gradient of the loss on the minibatch; 2. Adam step (warmup + cosine)
        loss, grads = jax.value_and_grad(loss_fn)(state.params["net"], state.params["obs_norm"], batch)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params["net"])
        net_params = jax.tree_util.tree_map(lambda p, u: p + u, state.params["net"], updates)
        new = state.replace(params={**state.params, "net": net_params}, opt_state=opt_state,
                            step=state.step + 1)
        return new, {"loss": loss}

    steps = config.loop.steps_per_chunk

    @jax.jit
    def train_chunk(state, key, d):
        return scan_updates(update, state, d, key, steps, config.batch_size, config.loop.scan_unroll)

    evaluate = None
    if val_data is not None:
        @jax.jit
        def evaluate(state, vd):
            val = batched_mean(lambda rows: row_loss(predict(state.params, rows["obs"]), target_of(rows)),
                               vd, config.eval_batch)
            return {"val_loss": val}

    return Trainer(kind=kind, config=config, network=spec, loop=config.loop,
                   samples_per_step=config.batch_size, init=init, train_chunk=train_chunk,
                   data=train_data, evaluate=evaluate, eval_data=val_data,
                   policy_params=lambda s: s.params, policy_fn=policy_fn)


def default_loop(total_steps: int = 600_000) -> LoopConfig:
    """Paper loop defaults: 600k steps, early-stopping patience 20 evaluations of 1000 steps each."""
    return LoopConfig(total_steps=total_steps, steps_per_chunk=1_000, patience=20)

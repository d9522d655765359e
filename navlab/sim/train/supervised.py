"""Supervised (imitation) training shared by PIL control (``bc``) and PIL trajectory.

One network, one optimiser, a per-row loss (plus the card's auxiliary losses); the state is a
:class:`TrainingState` whose ``params`` bundle the network, the observation normaliser and the
auxiliary modules' params; the policy params are the first two, so a policy_fn needs nothing else.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from navlab.sim import auxiliary
from navlab.sim.errors import ConfigError
from navlab.sim.nets import OBS_DIM, NetworkSpec, make_network, normalize, normalizer_fit, normalizer_identity
from navlab.sim.train.common import (LoopConfig, Trainer, TrainingState, make_evaluate, make_optimizer,
                                     scan_updates, to_device, train_eval_split, validate_dataset)


AUX_FOLD = 0x41555820  # "AUX ": auxiliary losses' randomness, apart from the minibatch draws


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

    row_loss(prediction [b, ...], target [b, ...]) -> [b]; the training loss is its batch mean plus
    the weighted losses of ``config.auxiliary`` (:mod:`navlab.sim.auxiliary`), each logged as
    ``aux/<name>``. Auxiliary params live in the state's ``params["aux"]`` and are trained with the
    network's by the same optimiser, but the policy params (what a checkpoint saves) hold only
    ``{"net", "obs_norm"}``; the held-out loss (early stopping) is the task's alone.
    ``extra_targets`` ({key: row shape}): more dataset columns the loss reads; row_loss's target is then
    the dict {target_key: ..., key: ...}. ``predict(params, obs)`` (params {"net", "obs_norm"}, raw obs)
    replaces the default prediction, the network on the normalised observation.
    """
    check_common(config)
    terms = tuple(getattr(config, "auxiliary", ()))
    auxiliary.check(terms)
    net = make_network(spec)
    targets = {target_key: target_shape, **(extra_targets or {})}
    validate_dataset(data, {"obs": (OBS_DIM,), **targets}, name=f"{kind} dataset")
    train_data, val_data = train_eval_split(to_device(data, ["obs", *targets]), config)
    optimizer = make_optimizer(config.learning_rate, config.warmup_steps, config.loop.total_steps,
                               config.min_lr_ratio, config.grad_clip)
    obs_norm = normalizer_fit(train_data["obs"]) if config.normalize_obs else normalizer_identity()
    dims = auxiliary.network_dims(net) if terms else {}

    def target_of(rows):
        return {k: rows[k] for k in targets} if extra_targets else rows[target_key]

    if predict is None:
        def predict(params, obs):
            return net.apply(params["net"], normalize(params["obs_norm"], obs))

    def init(key: jax.Array) -> TrainingState:
        # the network's key is the run's own (as without auxiliaries); the modules' is derived from it
        params = {"net": net.init(key), "obs_norm": obs_norm,
                  "aux": auxiliary.init(terms, jax.random.fold_in(key, 1), dims) if terms else {}}
        return TrainingState(params=params, opt_state=optimizer.init(_trained(params)),
                             step=jnp.zeros((), jnp.int32))

    def loss_fn(trained, norm, batch, key):
        loss = jnp.mean(row_loss(predict({"net": trained["net"], "obs_norm": norm}, batch["obs"]), target_of(batch)))
        aux_loss, logs = auxiliary.total_loss(terms, trained["aux"], {**batch, "obs": normalize(norm, batch["obs"])},
                                              lambda o: net.apply_aux(trained["net"], o)[1], key)
        return loss + aux_loss, logs

    def make_update(key: jax.Array):
        aux_key = jax.random.fold_in(key, AUX_FOLD)  # the chunk's key draws its minibatches; this, the modules'

        def update(state: TrainingState, batch: dict) -> tuple[TrainingState, dict]:
            # 1. gradient of the loss (task + auxiliaries) on the minibatch; 2. Adam step (warmup + cosine)
            (loss, logs), grads = jax.value_and_grad(loss_fn, has_aux=True)(
                _trained(state.params), state.params["obs_norm"], batch, jax.random.fold_in(aux_key, state.step))
            updates, opt_state = optimizer.update(grads, state.opt_state, _trained(state.params))
            trained = jax.tree_util.tree_map(lambda p, u: p + u, _trained(state.params), updates)
            new = state.replace(params={**state.params, **trained}, opt_state=opt_state, step=state.step + 1)
            return new, {"loss": loss, **logs}

        return update

    steps = config.loop.steps_per_chunk

    @jax.jit
    def train_chunk(state, key, d):
        return scan_updates(make_update(key), state, d, key, steps, config.batch_size, config.loop.scan_unroll)

    evaluate = make_evaluate(lambda state, rows: row_loss(predict(state.params, rows["obs"]), target_of(rows)),
                             val_data, config.eval_batch)
    return Trainer(kind=kind, config=config, network=spec, loop=config.loop,
                   samples_per_step=config.batch_size, init=init, train_chunk=train_chunk,
                   data=train_data, evaluate=evaluate, eval_data=val_data,
                   policy_params=policy_params, policy_fn=policy_fn)


def _trained(params: dict) -> dict:
    """What the optimiser updates: the network and the auxiliary modules (not the fitted normaliser)."""
    return {"net": params["net"], "aux": params["aux"]}


def policy_params(state: TrainingState) -> dict:
    """The saved policy's params {"net", "obs_norm"}: auxiliary modules never reach a checkpoint."""
    return {"net": state.params["net"], "obs_norm": state.params["obs_norm"]}


def default_loop(total_steps: int = 600_000) -> LoopConfig:
    """Paper loop defaults: 600k steps, early-stopping patience 20 evaluations of 1000 steps each."""
    return LoopConfig(total_steps=total_steps, steps_per_chunk=1_000, patience=20)

"""Auxiliary modules around the core network: plugin (init, loss) pairs whose weighted losses a trainer adds.

A workspace plugin registers ``@register("auxiliary", "<name>", params=...)`` on a factory; the lab
calls ``factory(**params)`` in the job process and puts the pair it returns in :data:`PLUGIN_AUXILIARY`
(navlab.sim never imports the lab)::

    init(key, dims) -> aux_params            # dims = {"features": F, "core": 128, "obs": 75}
    loss(aux_params, batch, forward, key) -> scalar

``batch`` is the trainer's minibatch (``obs`` [B, 75] normalised as the network reads it, plus the
paradigm's targets); ``forward(obs) -> {"features": [B, F], "core": [B, 128]}`` runs the policy network
under its current parameters, so a loss on it trains the encoder and the core (it is differentiable).
Auxiliary parameters are trained with the policy's and are not part of the policy checkpoint: they
never change what the policy does at evaluation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from navlab.sim.errors import ConfigError

#: name -> (init, loss), filled by the lab in the job process (navlab.lab.trainers.install_plugins).
PLUGIN_AUXILIARY: dict[str, tuple[Callable, Callable]] = {}


class AuxTerm(NamedTuple):
    """One configured auxiliary module: its registered name and the weight of its loss."""

    name: str
    weight: float


def check(terms: tuple[AuxTerm, ...]) -> None:
    """Every configured auxiliary module is registered in this process, with a finite weight ≥ 0."""
    missing = sorted(t.name for t in terms if t.name not in PLUGIN_AUXILIARY)
    if missing:
        raise ConfigError(f"auxiliary modules {missing} are not registered in this process (registered: "
                          f"{sorted(PLUGIN_AUXILIARY) or 'none'}); the lab installs a workspace's plugins first")
    bad = [t for t in terms if not (t.weight >= 0.0 and jnp.isfinite(t.weight))]
    if bad:
        raise ConfigError(f"auxiliary weights must be finite and ≥ 0; got {[(t.name, t.weight) for t in bad]}")


def network_dims(network: Any) -> dict[str, int]:
    """The ``dims`` an auxiliary ``init`` receives for a policy network (a ``nets.Network``): the widths
    of ``forward``'s outputs and of the observation, found on abstract inputs (no compute)."""
    obs_dim = network.spec.obs_dim
    params = jax.eval_shape(network.init, jax.ShapeDtypeStruct((2,), jnp.uint32))
    _, aux = jax.eval_shape(network.apply_aux, params, jax.ShapeDtypeStruct((2, obs_dim), jnp.float32))
    return {"features": int(aux["features"].shape[-1]), "core": int(aux["core"].shape[-1]), "obs": int(obs_dim)}


def init(terms: tuple[AuxTerm, ...], key: jax.Array, dims: dict[str, int]) -> dict[str, Any]:
    """{name: aux_params} for the configured modules."""
    keys = jax.random.split(key, max(len(terms), 1))
    return {t.name: PLUGIN_AUXILIARY[t.name][0](k, dict(dims)) for t, k in zip(terms, keys)}


def total_loss(terms: tuple[AuxTerm, ...], aux_params: dict[str, Any], batch: dict[str, jax.Array],
               forward: Callable[[jax.Array], dict[str, jax.Array]], key: jax.Array
               ) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(Σ weight · loss, {"aux/<name>": loss}) over the configured modules (0 and {} when none)."""
    total, logs = jnp.float32(0.0), {}
    for t, k in zip(terms, jax.random.split(key, max(len(terms), 1))):
        value = jnp.asarray(PLUGIN_AUXILIARY[t.name][1](aux_params[t.name], batch, forward, k), jnp.float32)
        logs[f"aux/{t.name}"] = value
        total = total + t.weight * value
    return total, logs

"""DAgger's environment-free pieces: the mixture policy, the β schedule, dataset aggregation.

The loop itself needs the environment and the privileged expert (issue 5), so it is written once
they exist, as a host loop over rounds r = 0 … rounds − 1:

    1. roll out  π_r = β_r · expert + (1 − β_r) · student  (:func:`mix_commands`, per env and step);
    2. relabel   every visited observation with the expert's command;
    3. aggregate D ← D ∪ D_r  (:func:`aggregate`);
    4. retrain   ``bc.make_trainer(config.bc, D)`` + :func:`navlab.train.common.fit`
                 (warm-started from the last round's parameters if ``warm_start``).
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from navlab.train import bc
from navlab.train.errors import ConfigError, DatasetError


@dataclasses.dataclass(frozen=True)
class DAggerConfig:
    """DAgger rounds and the expert-mixture schedule β_r = beta0 · beta_decay^r."""

    rounds: int = 5
    beta0: float = 1.0
    beta_decay: float = 0.5
    episodes_per_round: int = 512
    warm_start: bool = True
    bc: bc.BCConfig = bc.BCConfig()

    def validate(self) -> "DAggerConfig":
        """Raise :class:`ConfigError` on an out-of-range value; return self."""
        if self.rounds < 1:
            raise ConfigError(f"rounds {self.rounds!r} must be ≥ 1")
        if not 0.0 <= self.beta0 <= 1.0 or not 0.0 <= self.beta_decay <= 1.0:
            raise ConfigError(f"beta0 {self.beta0!r} and beta_decay {self.beta_decay!r} must be in [0, 1]")
        if self.episodes_per_round < 1:
            raise ConfigError(f"episodes_per_round {self.episodes_per_round!r} must be ≥ 1")
        return self


def beta_for_round(config: DAggerConfig, round_index: int) -> float:
    """β of round r: the probability that the expert, not the student, drives a step."""
    return float(config.beta0 * config.beta_decay ** round_index)


def mix_commands(key: jax.Array, beta: float | jax.Array, student: jax.Array, expert: jax.Array) -> jax.Array:
    """Per row, the expert's command with probability β, else the student's. [B, 3] -> [B, 3]."""
    use_expert = jax.random.uniform(key, student.shape[:-1]) < beta
    return jnp.where(use_expert[..., None], expert, student)


def aggregate(*datasets: Mapping) -> dict[str, np.ndarray]:
    """Concatenate datasets row-wise; all must have the same keys and trailing shapes."""
    if not datasets:
        raise DatasetError("aggregate needs at least one dataset")
    keys = sorted(datasets[0])
    for i, d in enumerate(datasets[1:], 1):
        if sorted(d) != keys:
            raise DatasetError(f"dataset {i} has keys {sorted(d)}, dataset 0 has {keys}; they must match")
    out = {}
    for k in keys:
        shapes = {tuple(np.shape(d[k])[1:]) for d in datasets}
        if len(shapes) != 1:
            raise DatasetError(f"key {k!r} has trailing shapes {sorted(shapes)} across datasets; they must match")
        out[k] = np.concatenate([np.asarray(d[k]) for d in datasets], axis=0)
    return out

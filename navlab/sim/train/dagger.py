"""DAgger: the mixture policy, the β schedule, dataset aggregation and the round loop on the env.

:func:`run_dagger` trains BC on the initial expert data, then runs a host loop over rounds
r = 0 … rounds − 1:

    1. roll out  π_r = β_r · expert + (1 − β_r) · student  (:func:`mix_commands`, per env and step);
    2. relabel   every visited observation with the expert's command (after the card's expert
                 layers, ``expert_layers``: the same expert that made the demonstrations);
    3. aggregate D ← D ∪ D_r  (:func:`aggregate`);
    4. retrain   ``bc.make_trainer(config.bc, D)`` + :func:`navlab.sim.train.common.fit`
                 (warm-started from the last round's parameters if ``warm_start``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.train import bc
from navlab.sim.errors import ConfigError, DatasetError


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


def default_config() -> DAggerConfig:
    """DAgger's defaults (5 rounds, β0 1 halving, 512 episodes a round) over PIL control's BC student."""
    return DAggerConfig()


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


# --------------------------------------------------------------------------- the round loop


@dataclasses.dataclass(frozen=True)
class DAggerResult:
    """Outcome of :func:`run_dagger`: the final student (saved-policy params {"net", "obs_norm"}),
    the aggregated dataset, one record per round (index -1 = the initial BC student) and the last
    BC trainer (its ``policy_fn`` runs ``params``)."""

    params: Any
    data: dict
    rounds: list
    trainer: Any
    initial_params: Any


def make_collector(env: Any, student_fn: Callable, max_steps: int, episodes: int,
                   expert_layers: tuple = ()) -> Callable:
    """Jitted ``collect(params, key, beta) -> (obs [T, E, 75], expert_cmd [T, E, 3], alive [T, E], outcome [E])``.

    Runs E = ``episodes`` fresh episodes of the privileged ``env`` for at most T = ``max_steps``
    steps (whole episodes, ``step_frozen``), driving each step with :func:`mix_commands` of the
    student ``student_fn(params, obs [E, 75])`` and the expert; every visited state is labelled with
    the expert's command (through ``expert_layers``, resolved layer functions); ``alive`` marks the
    steps taken before the episode ended.
    """
    from navlab.sim.expert import make_expert

    expert = jax.vmap(make_expert(env, layers=expert_layers))
    step = jax.vmap(env.step_frozen)

    @jax.jit
    def collect(params, key, beta):
        k_reset, k_mix = jax.random.split(key)
        del key
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))
        buf = (jnp.zeros((max_steps, episodes, s0.obs.shape[-1]), jnp.float32),
               jnp.zeros((max_steps, episodes, 3), jnp.float32), jnp.zeros((max_steps, episodes), bool))

        def body(carry):
            s, (obs, act, alive), t = carry
            e_cmd = expert(s)
            cmd = mix_commands(jax.random.fold_in(k_mix, t), beta, student_fn(params, s.obs), e_cmd)
            buf = (obs.at[t].set(s.obs), act.at[t].set(e_cmd), alive.at[t].set(~s.done))
            return step(s, cmd), buf, t + 1

        s, buf, _ = jax.lax.while_loop(lambda c: (~jnp.all(c[0].done)) & (c[2] < max_steps), body, (s0, buf, 0))
        return (*buf, s.outcome)

    return collect


def _rows(obs, act, alive) -> dict[str, np.ndarray]:
    alive = np.asarray(alive)
    return {"obs": np.asarray(obs)[alive], "action": np.asarray(act)[alive]}


def expert_dataset(key: jax.Array, episodes: int, *, env_config: Any = None, max_steps: int = 3000) -> dict:
    """{"obs" [N, 75], "action" [N, 3]} of ``episodes`` pure-expert episodes (DAgger's D_0)."""
    from navlab.sim.env import make_env

    env = make_env(env_config, privileged=True)
    collect = make_collector(env, lambda p, obs: jnp.zeros(obs.shape[:-1] + (3,)), max_steps, episodes)
    obs, act, alive, _ = collect(None, key, 1.0)
    return _rows(obs, act, alive)


def run_dagger(config: DAggerConfig, initial_data: Mapping, key: jax.Array, progress: Callable | None = None, *,
               env_config: Any = None, max_steps: int = 3000, expert_layers=()) -> DAggerResult:
    """DAgger (Ross et al. 2011) on the environment: BC on ``initial_data``, then ``config.rounds``
    rounds of roll out (β_r mixture) -> relabel with the expert -> aggregate -> retrain BC.

    initial_data: {"obs" [N, 75], "action" [N, 3]} expert demonstrations; key: the run's PRNG key
    (round r uses ``fold_in(key, r + 1)``); progress(record) is called after the initial fit and
    every round with {"round", "beta", "rows_added", "rows_total", "rollout_success", "val_loss"} and the
    student's auxiliary losses ``aux/<name>`` (of the fit's last chunk) when ``config.bc.auxiliary`` has any;
    expert_layers: [(name, params), ...] of navlab.sim.expert.PLUGIN_EXPERT_LAYERS, the card's expert
    layers, so the relabelling expert is the one that made ``initial_data``.
    """
    from navlab.sim.expert import resolve_layers
    from navlab.sim.env import SUCCESS, make_env
    from navlab.sim.train.common import aux_logs, fit

    config.validate()
    env = make_env(env_config, privileged=True)
    data = aggregate({k: np.asarray(initial_data[k], np.float32) for k in ("obs", "action")})
    trainer = bc.make_trainer(config.bc, data)
    res = fit(trainer, jax.random.fold_in(key, 0))
    params, initial_params = res.params, res.params
    records = [{"round": -1, "beta": None, "rows_added": int(data["obs"].shape[0]),
                "rows_total": int(data["obs"].shape[0]), "rollout_success": None, "val_loss": res.best_val_loss,
                **aux_logs(res)}]
    if progress is not None:
        progress(records[-1])
    collect = make_collector(env, trainer.policy_fn, max_steps, config.episodes_per_round,
                             resolve_layers(expert_layers))
    for r in range(config.rounds):
        k_round = jax.random.fold_in(key, r + 1)
        k_roll, k_fit = jax.random.split(k_round)
        beta = beta_for_round(config, r)
        # 1-2. roll out the β-mixture, label every visited state with the expert's command
        obs, act, alive, outcome = collect(params, k_roll, beta)
        new = _rows(obs, act, alive)
        # 3. aggregate
        data = aggregate(data, new)
        # 4. retrain (warm start: the last student's network and normaliser)
        trainer = bc.make_trainer(config.bc, data)
        if config.warm_start:  # the whole trained params: network, normaliser and auxiliary modules
            prev, fresh_init = res.state.params, trainer.init
            trainer = trainer._replace(init=lambda k, fi=fresh_init, p=prev: fi(k).replace(params=p))
        res = fit(trainer, k_fit)
        params = res.params
        records.append({"round": r, "beta": beta, "rows_added": int(new["obs"].shape[0]),
                        "rows_total": int(data["obs"].shape[0]),
                        "rollout_success": float(np.mean(np.asarray(outcome) == SUCCESS)),
                        "val_loss": res.best_val_loss, **aux_logs(res)})
        if progress is not None:
            progress(records[-1])
    return DAggerResult(params=params, data=data, rounds=records, trainer=trainer, initial_params=initial_params)

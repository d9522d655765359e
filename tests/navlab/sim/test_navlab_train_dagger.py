"""DAgger on the environment: rollouts of the β-mixture relabelled by the expert improve on BC."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim.nets import NetworkSpec, unit_to_command
from navlab.sim.train import bc, dagger
from navlab.sim.train.common import LoopConfig

EVAL_EPISODES = 10


def random_policy(params, obs):
    del params
    seed = jax.lax.bitcast_convert_type(jnp.sum(obs * jnp.arange(1.0, 76.0)), jnp.uint32)
    return unit_to_command(jax.random.uniform(jax.random.PRNGKey(seed), (3,), minval=-1.0, maxval=1.0))


@pytest.mark.slow
def test_collector_labels_every_visited_state_with_the_expert():
    from navlab import make_env
    from navlab.sim.expert import make_expert

    env = make_env(privileged=True)
    collect = dagger.make_collector(env, lambda p, obs: jnp.zeros(obs.shape[:-1] + (3,)), 40, 4)
    obs, act, alive, outcome = collect(None, jax.random.PRNGKey(0), 0.5)
    assert obs.shape == (40, 4, 75) and act.shape == (40, 4, 3) and alive.shape == (40, 4)
    assert bool(jnp.all(alive[0]))  # every episode's first state is recorded
    # the recorded label of the first state is the expert's command there
    s0 = jax.vmap(env.reset)(jax.random.split(jax.random.split(jax.random.PRNGKey(0))[0], 4))
    np.testing.assert_allclose(np.asarray(act[0]), np.asarray(jax.vmap(make_expert(env))(s0)), atol=1e-4)
    np.testing.assert_allclose(np.asarray(obs[0]), np.asarray(s0.obs), atol=1e-4)


@pytest.mark.slow
def test_dagger_beats_random_and_reports_rounds(capsys):
    from navlab.sim.evaluation import evaluate

    initial = dagger.expert_dataset(jax.random.PRNGKey(1), 8, max_steps=1500)
    cfg = dagger.DAggerConfig(rounds=2, beta0=0.5, beta_decay=0.5, episodes_per_round=16, bc=dataclasses.replace(
        bc.default_config(), network=NetworkSpec(hidden=(64, 64)), warmup_steps=100, batch_size=256,
        loop=LoopConfig(total_steps=2000, steps_per_chunk=500, patience=20)))
    records = []
    res = dagger.run_dagger(cfg, initial, jax.random.PRNGKey(2), progress=records.append, max_steps=1500)
    assert [r["round"] for r in records] == [-1, 0, 1] and [r["beta"] for r in records[1:]] == [0.5, 0.25]
    assert records[-1]["rows_total"] == sum(r["rows_added"] for r in records) == res.data["obs"].shape[0]
    ev_rand = evaluate(random_policy, {}, episodes=EVAL_EPISODES)
    ev_bc = evaluate(res.trainer.policy_fn, res.initial_params, episodes=EVAL_EPISODES)
    ev = evaluate(res.trainer.policy_fn, res.params, episodes=EVAL_EPISODES)
    with capsys.disabled():
        print(f"\n[dagger] rows {records[0]['rows_total']} -> {records[-1]['rows_total']}; composite: DAgger "
              f"{ev.composite:.1f}, initial BC {ev_bc.composite:.1f}, random {ev_rand.composite:.1f}; "
              f"success@0.04 {ev.per_density[0.04]['success']:.2f} / {ev_bc.per_density[0.04]['success']:.2f} / "
              f"{ev_rand.per_density[0.04]['success']:.2f}")
    assert ev.composite > ev_rand.composite + 20.0
    assert ev.composite > ev_bc.composite  # the aggregated on-policy data helps the student
    assert ev.per_density[0.04]["success"] > ev_rand.per_density[0.04]["success"] + 0.3

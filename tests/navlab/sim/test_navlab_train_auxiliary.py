"""Auxiliary losses in the supervised trainers (PIL control, PIL trajectory; DAgger's student is BC),
and IQL's actor reading a plugin encoder: what a card's `network.auxiliary` / `network.encoder` does."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim import auxiliary, nets
from navlab.sim.auxiliary import AuxTerm
from navlab.sim.checkpoints import load_checkpoint, save_checkpoint
from navlab.sim.errors import ConfigError
from navlab.sim.train import bc, iql, trajectory
from navlab.sim.train.common import LoopConfig, fit


def probe():
    """A linear probe that reads the goal distance off the core: it has params, and trains them."""
    def init(key, dims):
        return {"w": jax.random.normal(key, (dims["core"],)) * 0.01, "b": jnp.zeros(())}

    def loss(params, batch, forward, key):
        core = forward(batch["obs"])["core"]
        return jnp.mean(jnp.square(core @ params["w"] + params["b"] - batch["obs"][:, 0]))

    return init, loss


@pytest.fixture
def registered():
    auxiliary.PLUGIN_AUXILIARY["probe"] = probe()
    yield
    auxiliary.PLUGIN_AUXILIARY.clear()


def bc_data(n=400):
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, (n, 75)).astype(np.float32)
    return {"obs": obs, "action": np.stack([1.5 * obs[:, 2], 0.6 * obs[:, 1] - 0.3, obs[:, 3] - 0.5], -1)}


def small(cfg, terms=()):
    return dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, hidden=(32, 16)), batch_size=32,
                               warmup_steps=2, loop=LoopConfig(total_steps=60, steps_per_chunk=20), auxiliary=terms)


@pytest.mark.slow
def test_bc_trains_the_auxiliary_beside_the_network_logs_it_and_saves_only_the_policy(registered):
    trainer = bc.make_trainer(small(bc.default_config(), (AuxTerm("probe", 1.0),)), bc_data())
    start = trainer.init(jax.random.PRNGKey(0))
    result = fit(trainer, jax.random.PRNGKey(0))
    logged = [h["aux/probe"] for h in result.history]
    assert len(logged) == 3 and all(np.isfinite(logged)) and logged[-1] < logged[0]
    # the probe's params moved with the network's (one optimiser) ...
    assert not np.allclose(result.state.params["aux"]["probe"]["w"], start.params["aux"]["probe"]["w"])
    # ... but the policy params (what a checkpoint saves) are the network and the normaliser alone
    assert set(result.params) == {"net", "obs_norm"}
    assert result.params["net"]["mlp"][0]["w"].shape == (75, 32)


@pytest.mark.slow
def test_a_zero_weight_auxiliary_leaves_the_network_as_without_one(registered):
    plain = fit(bc.make_trainer(small(bc.default_config()), bc_data()), jax.random.PRNGKey(3))
    zero = fit(bc.make_trainer(small(bc.default_config(), (AuxTerm("probe", 0.0),)), bc_data()), jax.random.PRNGKey(3))
    weighted = fit(bc.make_trainer(small(bc.default_config(), (AuxTerm("probe", 5.0),)), bc_data()),
                   jax.random.PRNGKey(3))
    for a, b in zip(jax.tree_util.tree_leaves(plain.params), jax.tree_util.tree_leaves(zero.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    assert not np.allclose(plain.params["net"]["mlp"][0]["w"], weighted.params["net"]["mlp"][0]["w"])
    assert "aux/probe" not in plain.history[-1] and "aux/probe" in zero.history[-1]


def test_trajectory_trains_with_an_auxiliary_and_its_held_out_loss_is_the_tasks(registered):
    data = bc_data()
    data = {"obs": data["obs"], "waypoints": np.tile(data["obs"][:, 2:4, None], (1, 1, 10)).transpose(0, 2, 1)}
    result = fit(trajectory.make_trainer(small(trajectory.default_config(), (AuxTerm("probe", 1.0),)), data),
                 jax.random.PRNGKey(0))
    last = result.history[-1]
    assert np.isfinite(last["aux/probe"]) and last["loss"] > last["aux/probe"]  # total = task + probe
    assert set(result.params) == {"net", "obs_norm"}


def test_an_unregistered_auxiliary_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"auxiliary modules \['nope'\] are not registered.*registered: none"):
        bc.make_trainer(small(bc.default_config(), (AuxTerm("nope", 1.0),)), bc_data())


@pytest.mark.slow
def test_iql_actor_reads_a_plugin_encoder_and_its_checkpoint_carries_it(tmp_path):
    def init(key, obs_dim):
        return {"w": jax.random.normal(key, (obs_dim, 8)) * 0.1}

    nets.PLUGIN_ENCODERS["proj8"] = (init, lambda p, obs: jnp.tanh(obs @ p["w"]))
    try:
        cfg = iql.with_actor_encoder(dataclasses.replace(iql.default_config(), batch_size=32, warmup_steps=2,
                                                         loop=LoopConfig(total_steps=20, steps_per_chunk=20)), "proj8")
        assert cfg.networks.actor.encoder == "proj8" and cfg.networks.critic.encoder == "mlp"
        data = bc_data()
        data.update(next_obs=data["obs"][::-1].copy(), done=np.zeros(400, np.float32), reward=data["obs"][:, 0])
        trainer = iql.make_trainer(cfg, data)
        result = fit(trainer, jax.random.PRNGKey(0))
        state = result.state
        assert state.actor["encoder"]["w"].shape == (75, 8) and state.actor["mlp"][0]["w"].shape == (8, 256)
        assert "encoder" not in state.value and "encoder" not in state.critics
        path = tmp_path / "policy.npz"
        save_checkpoint(path, result.params, kind="iql", network=cfg.networks.actor, config=cfg, metrics={})
        template = {"net": nets.make_network(cfg.networks.actor).init(jax.random.PRNGKey(1)),
                    "obs_norm": nets.normalizer_identity()}
        loaded = load_checkpoint(path, template, kind="iql", network=cfg.networks.actor).state
        np.testing.assert_allclose(np.asarray(loaded["net"]["encoder"]["w"]), np.asarray(state.actor["encoder"]["w"]))
        obs = jnp.asarray(data["obs"][:4])
        np.testing.assert_allclose(np.asarray(trainer.policy_fn(loaded, obs)),
                                   np.asarray(trainer.policy_fn(result.params, obs)), rtol=1e-6)
    finally:
        del nets.PLUGIN_ENCODERS["proj8"]

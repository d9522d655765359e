"""Auxiliary plugins through the lab: a card's `network.auxiliary` reaches the supervised trainers with
its params, the shipped density-invariance example trains and leaves a checkpoint that loads with no
plugin, paradigms without auxiliary losses refuse them, IQL's actor takes the card's encoder, and the
jailed shape check names a wrong auxiliary plugin."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.lab import components, plugin_api, plugin_check, sandbox, trainers
from navlab.lab.workspace import CONFIG, config_toml
from navlab.sim import auxiliary, nets
from navlab.sim.checkpoints import save_checkpoint
from navlab.sim.train import bc
from navlab.sim.train.common import fit
from tests.navlab.diag_support import tiny_config
from tests.navlab.plugin_support import examples_loaded

EXAMPLE = Path(components.__file__).parent / "examples" / "plugins" / "density_invariance_aux.py"
AUX = {"name": "density-invariance", "weight": 0.5, "params": {"thin": 0.5, "phantoms": 3}}


@pytest.fixture
def example():
    """Load the example as a job process does; forget it afterwards (the registries are global)."""
    with examples_loaded(EXAMPLE.name):
        yield


def with_(exp, **fields):
    return exp.model_validate({**exp.model_dump(mode="json"), **fields})


def card(paradigm_exp=None, **network):
    exp = paradigm_exp or tiny_config()
    return with_(exp, network={**exp.network.model_dump(mode="json"), **network},
                 trainer={"steps": 40, "steps_per_chunk": 20, "batch_size": 32, "warmup_steps": 2})


@pytest.mark.slow
def test_the_example_trains_beside_pil_control_and_the_checkpoint_loads_without_plugins(example, tmp_path):
    exp = card(auxiliary=[AUX])
    cfg = trainers.trainer_config(exp)
    assert cfg.auxiliary == (auxiliary.AuxTerm("density-invariance", 0.5),)
    assert "density-invariance" in auxiliary.PLUGIN_AUXILIARY  # built with the card's params
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, (400, 75)).astype(np.float32)
    data = {"obs": obs, "action": np.stack([1.5 * obs[:, 2], 0.6 * obs[:, 1] - 0.3, obs[:, 3] - 0.5], -1)}
    result = fit(bc.make_trainer(cfg, data), jax.random.PRNGKey(0))
    assert all(np.isfinite(h["aux/density-invariance"]) and h["aux/density-invariance"] > 0 for h in result.history)
    path = tmp_path / "policy.npz"
    save_checkpoint(path, result.params, kind=exp.paradigm, network=trainers.policy_spec(exp, cfg), config=cfg,
                    metrics={})
    components._REGISTRY.pop(("auxiliary", "density-invariance"))
    auxiliary.PLUGIN_AUXILIARY.clear()  # an evaluation process: no plugin loaded
    policy, params, _ = trainers.load_policy(exp, str(path))
    x = jnp.asarray(obs[:8])
    np.testing.assert_allclose(np.asarray(policy(params, x)), np.asarray(trainers.make_policy(exp, cfg)(
        result.params, x)), rtol=1e-6)


def test_the_example_pulls_a_perturbed_observation_towards_the_clean_one(example):
    init, loss = trainers.auxiliary_pair("density-invariance", {"thin": 0.0, "phantoms": 0})
    forward = lambda o: {"core": jnp.tanh(o @ jnp.ones((75, 4)) * 0.1)}  # noqa: E731
    obs = jax.random.uniform(jax.random.PRNGKey(0), (16, 75))
    assert float(loss(init(None, {}), {"obs": obs}, forward, jax.random.PRNGKey(1))) == 0.0  # nothing perturbed
    _, strong = trainers.auxiliary_pair("density-invariance", {"thin": 0.5, "phantoms": 3})
    assert float(strong({}, {"obs": obs}, forward, jax.random.PRNGKey(1))) > 0.0


def test_auxiliary_params_the_factory_refuses_are_a_clear_error(example):
    with pytest.raises(trainers.PipelineError, match=r"auxiliary plugin 'density-invariance'.*refused params "
                                                     r"\{'radius': 2.0\}.*its registered params are"):
        trainers.trainer_config(card(auxiliary=[{"name": "density-invariance", "params": {"radius": 2.0}}]))


def test_iql_takes_no_auxiliary_but_its_actor_takes_the_cards_encoder():
    from navlab.lab.anchors import anchor_config

    iql = anchor_config("iql", "tiny")
    with pytest.raises(trainers.PipelineError, match=r"network.auxiliary \['density-invariance'\]: the iql trainer "
                                                     "takes no auxiliary losses"):
        trainers.trainer_config(card(iql, auxiliary=[AUX]))
    cfg = trainers.trainer_config(card(iql, encoder="attention"))
    assert cfg.networks.actor.encoder == "attention"
    assert cfg.networks.critic.encoder == cfg.networks.value.encoder == "mlp"
    assert trainers.policy_spec(card(iql, encoder="attention"), cfg).encoder == "attention"


BAD = '''
import jax.numpy as jnp
from navlab.lab.components import register

@register("auxiliary", "per-row")
def per_row():
    return (lambda key, dims: {}), (lambda p, batch, forward, key: jnp.sum(forward(batch["obs"])["core"], -1))

@register("auxiliary", "nan")
def nan(scale=1.0):
    # finite at its default scale, -inf at the card's 3: the check builds it with the card's params
    return (lambda key, dims: {}), (lambda p, batch, forward, key: jnp.log(3.0 - scale) * jnp.mean(batch["action"]))
'''


@pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(), reason="the shape check runs only in the bubblewrap jail")
@pytest.mark.slow
def test_the_jailed_check_runs_auxiliaries_with_the_cards_params_and_names_each_wrong_one(tmp_path):
    ws = tmp_path / "ws"
    (ws / "plugins").mkdir(parents=True)
    (ws / "plugins" / EXAMPLE.name).write_text(EXAMPLE.read_text())
    (ws / CONFIG).write_text(config_toml(card(auxiliary=[AUX])))
    assert plugin_check.problems(ws, tmp_path / "lab") == []
    (ws / "plugins" / "bad.py").write_text(BAD)
    (ws / CONFIG).write_text(config_toml(card(auxiliary=[{"name": "density-invariance", "params": {"radius": 1.0}},
                                                         {"name": "nan", "params": {"scale": 3.0}}])))
    [problem] = plugin_check.problems(ws, tmp_path / "lab")
    assert "auxiliary plugin 'per-row' returned (4,) for a minibatch of 4" in problem and "expected one scalar" in problem
    assert "auxiliary plugin 'nan' gave a non-finite loss" in problem
    assert "auxiliary plugin 'density-invariance'" in problem and "refused params {'radius': 1.0}" in problem


def test_the_plugin_api_documents_the_auxiliary_kind_and_ships_the_example():
    text = plugin_api.document()
    for needle in ("## Auxiliary", "init(key, dims) -> aux_params", "loss(aux_params, batch, forward, key)",
                   "`aux/<name>`", "### density_invariance_aux.py", '@register("auxiliary", "density-invariance"'):
        assert needle in text, needle
    assert nets.OBS_DIM == 75

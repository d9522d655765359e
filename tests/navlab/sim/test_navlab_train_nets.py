"""Networks of navlab.sim.nets: shapes, output ranges, attention gate, normaliser, bad specs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim import nets
from navlab.sim.errors import ConfigError

OBS = jax.random.uniform(jax.random.PRNGKey(1), (5, 75))


def test_paper_core_mlp_size_and_command_range():
    net = nets.make_network(nets.NetworkSpec())
    params = net.init(jax.random.PRNGKey(0))
    # (75·512 + 512) + (512·256 + 256) + (256·128 + 128) + (128·3 + 3) = 38,912 + 131,328 + 32,896 + 387
    assert nets.param_count(params) == 203_523
    out = net.apply(params, 100.0 * OBS - 50.0)
    assert out.shape == (5, 3)
    assert np.all(np.asarray(out) >= nets.CMD_LOW - 1e-6) and np.all(np.asarray(out) <= nets.CMD_HIGH + 1e-6)


def test_unit_command_round_trip():
    cmd = jnp.array([[0.0, -0.6, -1.2], [1.5, 0.6, 1.2], [0.75, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(nets.command_to_unit(cmd)), [[-1, -1, -1], [1, 1, 1], [0, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(nets.unit_to_command(nets.command_to_unit(cmd))), np.asarray(cmd), atol=1e-6)


@pytest.mark.parametrize("head,shape", [("command", (5, 3)), ("categorical", (5, 3, 7)),
                                        ("waypoints", (5, 10, 2)), ("scalar", (5,))])
@pytest.mark.parametrize("encoder", ["mlp", "attention"])
@pytest.mark.slow
def test_head_shapes(head, shape, encoder):
    spec = nets.NetworkSpec(hidden=(16,), head=head, n_bins=7, encoder=encoder)
    net = nets.make_network(spec)
    out = net.apply(net.init(jax.random.PRNGKey(0)), OBS)
    assert out.shape == shape
    if head == "waypoints":
        assert float(jnp.max(jnp.abs(out))) <= 5.0


def test_gaussian_head_and_log_prob():
    net = nets.make_network(nets.NetworkSpec(hidden=(16,), head="gaussian"))
    mean, log_std = net.apply(net.init(jax.random.PRNGKey(0)), OBS)
    assert mean.shape == (5, 3) and log_std.shape == (3,)
    # standard normal at 0 in 3-d: −3/2 log(2π)
    lp = nets.gaussian_log_prob(jnp.zeros(3), jnp.zeros(3), jnp.zeros(3))
    assert float(lp) == pytest.approx(-1.5 * np.log(2 * np.pi), rel=1e-6)
    assert float(nets.gaussian_entropy(jnp.zeros(3))) == pytest.approx(1.5 * np.log(2 * np.pi * np.e), rel=1e-6)


def test_critic_takes_action():
    net = nets.make_network(nets.NetworkSpec(hidden=(16,), head="scalar", action_input=True))
    p = net.init(jax.random.PRNGKey(0))
    assert net.apply(p, OBS, jnp.zeros((5, 3))).shape == (5,)
    with pytest.raises(ConfigError, match="action"):
        net.apply(p, OBS)


@pytest.mark.slow
def test_attention_gate_exposed_and_uses_positional_code():
    spec = nets.NetworkSpec(hidden=(16,), encoder="attention")
    net = nets.make_network(spec)
    p = net.init(jax.random.PRNGKey(0))
    _, aux = net.apply_aux(p, OBS)
    alpha = np.asarray(aux["alpha"])
    assert alpha.shape == (5, 64) and np.all((alpha >= 0) & (alpha <= 1))
    # identical ranges on every beam: tokens differ only through the positional code i/64
    flat = jnp.concatenate([jnp.zeros((1, 2)), jnp.full((1, 64), 0.5), jnp.zeros((1, 9))], axis=1)
    _, aux = net.apply_aux(p, flat)
    assert np.std(np.asarray(aux["alpha"][0])) > 0
    feats, _ = nets.attention_apply(p["encoder"], OBS, spec.attention)
    assert feats.shape == (5, 192)


def test_categorical_helpers():
    centres = nets.bin_centres(3)
    np.testing.assert_allclose(np.asarray(centres), [[0, 0.75, 1.5], [-0.6, 0, 0.6], [-1.2, 0, 1.2]], atol=1e-6)
    logits = jnp.array([[[0.0, 10.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 10.0]]])
    np.testing.assert_allclose(np.asarray(nets.categorical_to_command(logits, "argmax")), [[0.75, -0.6, 1.2]], atol=1e-6)
    assert nets.command_to_bin(jnp.array([[1.4, 0.1, -1.2]]), 3).tolist() == [[2, 1, 0]]


def test_normalizer():
    x = jnp.array([[0.0, 1.0], [2.0, 1.0]])
    st = nets.normalizer_fit(x)
    np.testing.assert_allclose(np.asarray(st["mean"]), [1.0, 1.0])
    np.testing.assert_allclose(np.asarray(st["std"]), [1.0, 0.01])  # constant column floored at 1e-2
    np.testing.assert_allclose(np.asarray(nets.normalize(st, x)), [[-1.0, 0.0], [1.0, 0.0]])


@pytest.mark.parametrize("change,match", [({"activation": "sigmoidish"}, "activation"),
                                          ({"encoder": "cnn"}, "encoder"), ({"head": "x"}, "head"),
                                          ({"hidden": ()}, "hidden"), ({"hidden": (8, -1)}, "hidden"),
                                          ({"history": 4}, "history"), ({"history": -1}, "history")])
def test_bad_specs(change, match):
    with pytest.raises(ConfigError, match=match):
        nets.make_network(dataclasses.replace(nets.NetworkSpec(), **change))


def test_history_length_hides_older_commands():
    """history=h: the network's output depends on the h most recent commands only (obs[66:66+3h])."""
    full, one = (nets.make_network(nets.NetworkSpec(history=h)) for h in (3, 1))
    params = full.init(jax.random.PRNGKey(0))  # same shapes: a history-1 network loads these params
    obs = jax.random.uniform(jax.random.PRNGKey(1), (4, 75))
    older = obs.at[:, 69:75].set(obs[:, 69:75] + 1.0)  # change the 2nd and 3rd previous commands
    newest = obs.at[:, 66:69].set(obs[:, 66:69] + 1.0)
    np.testing.assert_array_equal(np.asarray(one.apply(params, obs)), np.asarray(one.apply(params, older)))
    assert not np.allclose(np.asarray(one.apply(params, obs)), np.asarray(one.apply(params, newest)))
    assert not np.allclose(np.asarray(full.apply(params, obs)), np.asarray(full.apply(params, older)))

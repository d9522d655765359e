"""PPO's critic-only features and auxiliary losses: the shipped examples (clearance_critic.py,
set_encoder_aux.py) reach the PPO learner through the lab's trainer resolution; a critic feature widens
the critic only (the actor's params and output are those of the control); an auxiliary loss trains the
actor's core and is logged as aux/<name>; the actor's checkpoint loads with no plugin present; wrong
plugins are named by the jailed shape check."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.lab import components, plugin_check, sandbox, trainers
from navlab.lab.anchors import anchor_config
from navlab.sim import auxiliary
from navlab.sim.checkpoints import save_checkpoint
from navlab.sim.errors import ConfigError
from navlab.sim.nets import NetworkSpec
from navlab.sim.step_quantities import CRITIC_QUANTITIES
from navlab.sim.train import ppo
from tests.navlab.plugin_support import examples_loaded

pytestmark = pytest.mark.slow  # each test compiles its own programs: minutes in all on 2 cores

EXAMPLES = Path(components.__file__).parent / "examples" / "plugins"
FEATURE = {"name": "nearest-clearance", "params": {"scale_m": 2.0}}
AUX = {"name": "set-encoder", "weight": 0.5, "params": {"width": 16, "embed": 8}}
SMALL = dict(policy=NetworkSpec(hidden=(16, 16), head="gaussian"), value=NetworkSpec(hidden=(16, 16), head="scalar"))


@pytest.fixture
def examples():
    """Load the two example plugins as a job process does; forget them afterwards (the registries are global)."""
    with examples_loaded("clearance_critic.py", "set_encoder_aux.py"):
        yield


def card(paradigm="ppo-privileged", **fields):
    data = anchor_config(paradigm, "tiny").model_dump(mode="json")
    network = {**data["network"], **fields.pop("network", {})}
    return anchor_config(paradigm, "tiny").model_validate({**data, "network": network, **fields})


def rollout(learner, state, width, key, T=4, B=16):
    """A synthetic rollout (no environment): uniform observations, a reward for going straight."""
    k_obs, k_act = jax.random.split(key)
    obs = jax.random.uniform(k_obs, (T, B, 75))
    critic_obs = jnp.concatenate([obs, jnp.zeros((T, B, width - 75))], -1)
    _, a, logp, v = jax.vmap(learner.act, in_axes=(None, 0, 0, 0))(state.params, obs, critic_obs,
                                                                   jax.random.split(k_act, T))
    return ppo.Rollout(obs, critic_obs, a, logp, v, -jnp.sum(jnp.square(a), -1), jnp.zeros((T, B)))


def test_the_card_maps_to_ppo_fields_and_binds_the_params(examples):
    exp = card(critic_features=[FEATURE], network={"auxiliary": [AUX]})
    cfg = trainers.trainer_config(exp)
    assert cfg.privileged and cfg.critic_features == ("nearest-clearance",)
    assert cfg.auxiliary == (auxiliary.AuxTerm("set-encoder", 0.5),)
    q = {"clearance": jnp.array([1.0, -0.5, 9.0]), "nearest_tree": jnp.array([[3.0, 4.0], [0.0, 0.0], [0.0, -2.0]])}
    np.testing.assert_allclose(np.asarray(ppo.PLUGIN_CRITIC_FEATURES["nearest-clearance"](q)),
                               [[0.5, 0.6, 0.8], [-0.25, 0.0, 0.0], [1.0, 0.0, -1.0]], atol=1e-6)
    init, _ = auxiliary.PLUGIN_AUXILIARY["set-encoder"]  # width 16, embed 8 from the card's params
    p = init(jax.random.PRNGKey(0), {"features": 75, "core": 128, "obs": 75})
    assert p["phi1"]["w"].shape == (3, 16) and p["probe"]["w"].shape == (128, 8)


def test_a_critic_feature_widens_the_critic_only(examples):
    cfg = dataclasses.replace(ppo.default_config(privileged=True), **SMALL, num_envs=16, unroll_length=4,
                              num_minibatches=2, update_epochs=1)
    plain, wide = ppo.make_learner(cfg), ppo.make_learner(cfg, critic_feature_dim=3)
    s0, s1 = plain.init(jax.random.PRNGKey(0)), wide.init(jax.random.PRNGKey(0))
    assert s0.params["value"]["mlp"][0]["w"].shape == (95, 16) and s1.params["value"]["mlp"][0]["w"].shape == (98, 16)
    for a, b in zip(jax.tree_util.tree_leaves(s0.params["policy"]), jax.tree_util.tree_leaves(s1.params["policy"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    obs = jax.random.uniform(jax.random.PRNGKey(3), (8, 75))
    np.testing.assert_array_equal(np.asarray(plain.policy_fn(s0.params, obs)), np.asarray(wide.policy_fn(s1.params, obs)))
    s1, _ = jax.jit(wide.update)(s1, rollout(wide, s1, 98, jax.random.PRNGKey(4)), jnp.zeros(16), jax.random.PRNGKey(5))
    assert set(ppo.export_policy_params(s1.params)) == {"net", "obs_norm"}  # what the checkpoint saves


def test_an_auxiliary_loss_is_logged_and_trains_the_actor_not_the_checkpoint(examples):
    trainers.install_plugins(card(network={"auxiliary": [AUX]}))
    base = dataclasses.replace(ppo.default_config(), **SMALL, num_envs=16, unroll_length=4, num_minibatches=2,
                               update_epochs=1)
    states = {}
    for weight in (0.0, 0.5):
        learner = ppo.make_learner(dataclasses.replace(base, auxiliary=(auxiliary.AuxTerm("set-encoder", weight),)))
        state = learner.init(jax.random.PRNGKey(0))
        assert set(state.params["aux"]["set-encoder"]) == {"phi1", "phi2", "rho", "head", "probe"}
        new, metrics = jax.jit(learner.update)(state, rollout(learner, state, 75, jax.random.PRNGKey(1)),
                                               jnp.zeros(16), jax.random.PRNGKey(2))
        assert float(metrics["aux/set-encoder"]) > 0 and np.isclose(float(metrics["aux/total"]),
                                                                     weight * float(metrics["aux/set-encoder"]))
        moved = not np.allclose(np.asarray(new.params["aux"]["set-encoder"]["probe"]["w"]),
                                np.asarray(state.params["aux"]["set-encoder"]["probe"]["w"]))
        assert moved == (weight > 0)  # the auxiliary's own params train with its weighted loss
        assert set(ppo.export_policy_params(new.params)) == {"net", "obs_norm"}
        states[weight] = new
    core = lambda s: np.asarray(s.params["policy"]["mlp"][0]["w"])  # noqa: E731  the weighted loss reaches the core
    assert not np.allclose(core(states[0.0]), core(states[0.5]))


def test_critic_quantities_measure_the_true_clearance():
    from navlab.sim.env import make_env

    env = make_env()
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 3))
    q = ppo.critic_quantities(env, s, None)
    assert {k: tuple(v.shape[1:]) for k, v in q.items() if k != "trees" and k != "tree_mask"} == {
        "obs": (75,), "clearance": (), "tree_clearance": (), "wall_clearance": (), "nearest_tree": (2,), "goal_dist": ()}
    assert set(q) == set(CRITIC_QUANTITIES) - {"waypoints"}
    c = env.config
    for b in range(3):  # numpy from the state's world-frame trees: robot edge to nearest trunk or wall
        pose = np.asarray(jax.vmap(env.body.pose)(s.body))[b]
        trees = np.asarray(s.episode.forest.trees[b])[np.asarray(s.episode.forest.mask[b]) > 0]
        gap = np.linalg.norm(trees - pose[:2], axis=-1).min() - c.tree_radius - c.robot_radius
        wall = min(pose[0], pose[1], c.room_size - pose[0], c.room_size - pose[1]) - c.robot_radius
        assert float(q["clearance"][b]) == pytest.approx(min(gap, wall), abs=1e-4)
        assert float(np.linalg.norm(q["nearest_tree"][b])) == pytest.approx(gap + c.tree_radius + c.robot_radius,
                                                                            abs=1e-4)
        lidar_min = float(np.asarray(s.obs[b, 2:66]).min()) * c.lidar_range  # LiDAR sees no closer than the truth
        assert lidar_min >= min(gap + c.robot_radius, wall + c.robot_radius) - 1e-3


def test_an_unregistered_critic_feature_or_auxiliary_is_refused_when_training_not_when_loading(tmp_path):
    exp = card(critic_features=[FEATURE], network={"auxiliary": [AUX]})
    cfg = trainers.trainer_config(exp)  # no plugin loaded: the evaluation resolves the card this way
    with pytest.raises(ConfigError, match=r"critic features \['nearest-clearance'\] are not registered"):
        ppo.make_trainer(cfg)
    with pytest.raises(ConfigError, match=r"auxiliary modules \['set-encoder'\] are not registered"):
        ppo.make_trainer(dataclasses.replace(cfg, critic_features=()))
    spec = trainers.policy_spec(exp, cfg)
    from navlab.sim.nets import make_network, normalizer_identity

    params = {"net": make_network(spec).init(jax.random.PRNGKey(0)), "obs_norm": normalizer_identity()}
    path = tmp_path / "policy.npz"
    save_checkpoint(path, params, kind=exp.paradigm, network=spec, config=cfg, metrics={})
    policy, loaded, _ = trainers.load_policy(exp, str(path))
    assert policy(loaded, jnp.zeros((2, 75))).shape == (2, 3)


def test_critic_features_on_a_paradigm_without_a_critic_are_refused():
    exp = card("pil-control", critic_features=[FEATURE])
    with pytest.raises(trainers.PipelineError, match=r"critic_features \['nearest-clearance'\] are for the PPO"):
        trainers.trainer_config(exp)


@pytest.mark.slow  # ~20 s on 2 shared cores: the privileged environment's jit
def test_privileged_ppo_trains_with_both_examples(examples):
    exp = card(critic_features=[FEATURE], network={"auxiliary": [AUX]},
               trainer={"num_envs": 8, "unroll_length": 5, "update_epochs": 1, "num_minibatches": 2,
                        "total_steps": 80, "updates_per_chunk": 2})
    cfg = dataclasses.replace(trainers.trainer_config(exp), **SMALL)
    trainer = ppo.make_trainer(cfg, env_config=trainers.online_env_config(exp))
    ts, m = trainer.train_chunk(trainer.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    assert np.all(np.asarray(m["critic_dim"]) == 75 + 20 + 3)
    assert np.all(np.asarray(m["aux/set-encoder"]) > 0) and all(np.all(np.isfinite(np.asarray(v))) for v in m.values())
    assert set(trainer.policy_params(ts)) == {"net", "obs_norm"}


BAD = '''
import jax.numpy as jnp
from navlab.lab.components import register

@register("critic_feature", "flat-clearance")
def flat():
    return lambda q: q["clearance"]            # [B], not [B, k]

@register("critic_feature", "needs-scale", params={"scale": "required"})
def needs(scale):
    return lambda q: q["clearance"][:, None] / scale

@register("auxiliary", "vector-loss")
def vector():
    return (lambda key, dims: {"w": jnp.zeros((dims["core"],))}), (lambda p, b, f, k: f(b["obs"])["core"] @ p["w"])

@register("auxiliary", "nan-loss")
def nan():
    return (lambda key, dims: {"w": jnp.ones(())}), (lambda p, b, f, k: jnp.log(-p["w"]))
'''


@pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(), reason="the shape check runs only in the bubblewrap jail")
def test_the_jailed_shape_check_passes_the_examples_and_names_wrong_critic_features_and_auxiliaries(tmp_path):
    ws = tmp_path / "ws"
    (ws / "plugins").mkdir(parents=True)
    for name in ("clearance_critic.py", "set_encoder_aux.py"):
        (ws / "plugins" / name).write_text((EXAMPLES / name).read_text())
    assert plugin_check.problems(ws, tmp_path / "lab") == []
    (ws / "plugins" / "bad.py").write_text(BAD)
    [problem] = plugin_check.problems(ws, tmp_path / "lab")
    assert "critic feature plugin 'flat-clearance' returned (4,) for 4 envs; expected [B, k]" in problem
    assert "critic_feature plugin 'needs-scale'" in problem and "refused params {}" in problem
    assert "auxiliary plugin 'vector-loss' returned (4,) for a minibatch of 4" in problem
    assert "expected one scalar loss, shape ()" in problem
    assert "auxiliary plugin 'nan-loss' gave a non-finite loss" in problem

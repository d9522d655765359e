"""Plugin encoders and reward terms reach the trainers: the shipped examples (navlab/lab/examples/plugins)
train at tiny scale through the lab's trainer resolution, the encoder's checkpoint loads, the reward
term is logged, and wrong shapes are refused naming the plugin."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.lab import components, plugin_api, plugin_check, sandbox, trainers
from navlab.sim import nets
from navlab.sim.checkpoints import save_checkpoint
from navlab.sim.errors import ConfigError
from navlab.sim.step_quantities import STEP_QUANTITIES
from navlab.sim.train import bc, ppo
from navlab.sim.train.common import fit
from tests.navlab.diag_support import tiny_config
from tests.navlab.plugin_support import examples_loaded

EXAMPLES = Path(components.__file__).parent / "examples" / "plugins"


@pytest.fixture
def examples():
    """Load the example plugins as a job process does; forget them afterwards (the registries are global)."""
    with examples_loaded():
        yield


def with_(exp, **fields):
    return exp.model_validate({**exp.model_dump(mode="json"), **fields})


def test_pil_control_card_with_the_example_encoder_trains_and_its_checkpoint_loads(examples, tmp_path):
    exp = tiny_config()
    exp = with_(exp, network={**exp.network.model_dump(mode="json"), "encoder": "sector-pool"},
                trainer={"steps": 40, "steps_per_chunk": 20, "batch_size": 32, "warmup_steps": 2})
    cfg = trainers.trainer_config(exp)
    spec = trainers.policy_spec(exp, cfg)
    assert spec.encoder == "sector-pool" and spec.hidden == (16, 16)
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, (400, 75)).astype(np.float32)
    data = {"obs": obs, "action": np.stack([1.5 * obs[:, 2], 0.6 * obs[:, 1] - 0.3, obs[:, 3] - 0.5], -1)}
    result = fit(bc.make_trainer(cfg, data), jax.random.PRNGKey(0))
    net_params = result.params["net"]
    # the encoder's params are part of the network's, in front of the core MLP (43 features in)
    assert net_params["encoder"]["w"].shape == (27, 32) and net_params["mlp"][0]["w"].shape == (43, 16)
    path = tmp_path / "policy.npz"
    save_checkpoint(path, result.params, kind=exp.paradigm, network=spec, config=cfg, metrics={})
    policy, params, _ = trainers.load_policy(exp, str(path))
    x = jnp.asarray(obs[:8])
    np.testing.assert_allclose(np.asarray(policy(params, x)), np.asarray(trainers.make_policy(exp, cfg)(
        result.params, x)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(params["net"]["encoder"]["w"]), np.asarray(net_params["encoder"]["w"]))


def test_an_encoder_of_the_wrong_shape_is_refused_naming_it():
    nets.PLUGIN_ENCODERS["flat-bad"] = (lambda key, d: {}, lambda p, obs: obs.sum(-1))  # [...] not [..., F]
    try:
        with pytest.raises(ConfigError, match=r"encoder plugin 'flat-bad' returned \(2,\).*expected features \[2, F\]"):
            nets.make_network(nets.NetworkSpec(hidden=(8,), encoder="flat-bad"))
    finally:
        del nets.PLUGIN_ENCODERS["flat-bad"]
    with pytest.raises(ConfigError, match="encoder 'flat-bad' is unknown"):
        nets.make_network(nets.NetworkSpec(hidden=(8,), encoder="flat-bad"))


@pytest.mark.slow  # ~15-20 s on 2 shared cores (the environment's jit)
def test_ppo_card_with_the_example_reward_term_trains_and_logs_it(examples):
    from navlab.lab.anchors import anchor_config

    exp = anchor_config("ppo", "small")
    exp = with_(exp, network={**exp.network.model_dump(mode="json"), "hidden": [16, 16]},
                reward={"clearance": 0.5, "smoothness": 2.0},
                trainer={"num_envs": 8, "unroll_length": 5, "update_epochs": 1, "num_minibatches": 2,
                         "total_steps": 80, "updates_per_chunk": 2})
    seen: list[set] = []  # a second term records the step's keys (at trace time): the documented table
    ppo.PLUGIN_REWARD_TERMS["keys"] = lambda step: (seen.append(set(step)), step["goal_dist"] * 0.0)[1]
    exp = with_(exp, reward={**exp.reward, "keys": 1.0})
    cfg = trainers.trainer_config(exp)
    assert cfg.plugin_rewards == (("clearance", 0.5), ("keys", 1.0)) and cfg.rewards.smoothness == 2.0
    cfg = dataclasses.replace(cfg, value=dataclasses.replace(cfg.value, hidden=(16, 16)))
    trainer = ppo.make_trainer(cfg, env_config=trainers.online_env_config(exp))
    ts, metrics = trainer.train_chunk(trainer.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    assert seen and seen[0] == set(STEP_QUANTITIES)
    clearance = np.asarray(metrics["reward/clearance"])
    assert clearance.shape == (2,) and np.all(np.isfinite(clearance)) and np.all(clearance <= 0.0)
    parts = sum(np.asarray(v) for k, v in metrics.items() if k.startswith("reward/") and k != "reward/total")
    np.testing.assert_allclose(parts, np.asarray(metrics["reward/total"]), rtol=1e-4, atol=1e-5)


def test_an_unregistered_reward_term_is_refused_with_the_names():
    from navlab.lab.anchors import anchor_config

    exp = with_(anchor_config("ppo", "small"), reward={"nope": 1.0})
    with pytest.raises(trainers.PipelineError, match=r"reward terms \['nope'\] are unknown.*plugin terms: none"):
        trainers.trainer_config(exp)


BAD_PLUGINS = '''
import jax.numpy as jnp
from navlab.lab.components import register

@register("encoder", "flat")
def flat():
    return (lambda key, d: {}), (lambda p, obs: obs.sum(-1))

@register("reward_term", "per-axis")
def per_axis(step):
    return step["command"]

@register("reward_term", "nan")
def nan(step):
    return jnp.log(-step["goal_dist"])
'''


@pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(), reason="the shape check runs only in the bubblewrap jail")
@pytest.mark.slow
def test_the_jailed_shape_check_passes_the_examples_and_names_each_wrong_plugin(tmp_path):
    (tmp_path / "ws" / "plugins").mkdir(parents=True)
    for path in EXAMPLES.glob("*.py"):
        (tmp_path / "ws" / "plugins" / path.name).write_text(path.read_text())
    assert plugin_check.problems(tmp_path / "ws", tmp_path / "lab") == []
    (tmp_path / "ws" / "plugins" / "bad.py").write_text(BAD_PLUGINS)
    [problem] = plugin_check.problems(tmp_path / "ws", tmp_path / "lab")
    assert problem.startswith("failed the shape check: ")
    assert "encoder plugin 'flat' returned (2,) for obs [2, 75]; expected features [2, F]" in problem
    assert "reward term plugin 'per-axis' returned (4, 3) for a step of 4 envs; expected one scalar per env" in problem
    assert "reward term plugin 'nan' returned NaN/inf" in problem


def test_a_workspace_without_plugin_encoders_or_terms_starts_no_check(tmp_path):
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "diag.py").write_text("x = 1\n")
    assert plugin_check.problems(tmp_path, tmp_path / "lab") == []  # no jail needed: nothing is run


def test_the_plugin_api_document_covers_each_kind_and_ships_the_examples():
    text = plugin_api.document()
    for needle in ("## Encoder", "init(key, obs_dim) -> params", "## Reward term", "`reward/<name>`",
                   "`action_head`", "expert layer", "`filter`", "`diagnostic`", "(512, 256, 128)",
                   "### sector_encoder.py", "### clearance_reward.py", '@register("encoder", "sector-pool"'):
        assert needle in text, needle
    assert "STEP_QUANTITIES_TABLE" not in text and "| `next_obs` | [B, 75] |" in text

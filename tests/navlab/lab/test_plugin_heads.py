"""Plugin action heads (PIL control, DAgger's student) and tracker heads after Pure Pursuit (PIL trajectory):
the shipped examples (navlab/lab/examples/plugins) train at tiny scale through the lab's trainer resolution,
their params are in the checkpoint, the loaded policy is the trained one, and wrong heads are refused."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.lab import components, plugin_api, plugin_check, sandbox, trainers
from navlab.lab.anchors import anchor_config
from navlab.sim import nets
from navlab.sim.checkpoints import read_checkpoint_meta, save_checkpoint
from navlab.sim.errors import ConfigError
from navlab.sim.train import bc, trajectory
from navlab.sim.train.common import fit
from tests.navlab.plugin_support import examples_loaded

EXAMPLES = Path(components.__file__).parent / "examples" / "plugins"
TINY = {"steps": 40, "steps_per_chunk": 20, "batch_size": 32, "warmup_steps": 2}


@pytest.fixture
def examples():
    """Load the example plugins as a job process does; forget them afterwards (the registries are global)."""
    with examples_loaded("lateral_nudge.py", "mlp_command_head.py"):
        yield


def card(paradigm: str, **network):
    exp = anchor_config(paradigm, "small")
    return exp.model_validate({**exp.model_dump(mode="json"), "trainer": TINY,
                               "network": {**exp.network.model_dump(mode="json"), "hidden": [16, 16], **network}})


def demos(n: int = 400) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, (n, 75)).astype(np.float32)
    action = np.stack([1.5 * obs[:, 2], 0.6 * obs[:, 3] - 0.3, obs[:, 4] - 0.5], -1).astype(np.float32)
    waypoints = np.cumsum(rng.uniform(0.0, 0.5, (n, 10, 2)), axis=1).astype(np.float32)
    return {"obs": obs, "action": action, "waypoints": waypoints}


def train_and_reload(exp, data, tmp_path: Path):
    cfg = trainers.trainer_config(exp)
    result = fit(trainers.trainer_module(exp.paradigm).make_trainer(cfg, trainers.offline_data(exp, data)),
                 jax.random.PRNGKey(0))
    path = tmp_path / f"{exp.paradigm}-{exp.network.head}-{exp.network.tracker_head}.npz"
    save_checkpoint(path, result.params, kind=exp.paradigm, network=trainers.policy_spec(exp, cfg), config=cfg,
                    metrics={})
    policy, params, _ = trainers.load_policy(exp, str(path))
    return cfg, result, policy, params, path


def test_a_plugin_action_head_trains_in_pil_control_and_its_checkpoint_carries_it(examples, tmp_path):
    exp = card("pil-control", head="mlp-command")
    cfg, result, policy, params, path = train_and_reload(exp, demos(), tmp_path)
    net = result.params["net"]
    # the head replaces the MLP's last layer: the MLP ends at the core (16 here, 128 pinned), the head's params follow
    assert [layer["w"].shape for layer in net["mlp"]] == [(75, 16), (16, 16)]
    assert net["head"]["w1"].shape == (16, 64) and net["head"]["w2"].shape == (64, 3)
    assert any("['head']" in p for p in read_checkpoint_meta(path)["paths"])
    x = jnp.asarray(demos()["obs"][:64])
    out = np.asarray(policy(params, x))
    np.testing.assert_allclose(out, np.asarray(trainers.make_policy(exp, cfg)(result.params, x)), rtol=1e-6)
    assert np.all(out >= nets.CMD_LOW) and np.all(out <= nets.CMD_HIGH)
    # BC trained the head on the command loss: its error fell from the initial network's
    initial = {"net": nets.make_network(cfg.network).init(jax.random.PRNGKey(0)), "obs_norm": params["obs_norm"]}
    target = demos()["action"][:64]
    before = np.asarray(bc.make_policy_fn(cfg.network)(initial, x))
    assert np.mean((out - target) ** 2) < np.mean((before - target) ** 2)


def test_dagger_students_take_the_plugin_action_head(examples):
    cfg = trainers.trainer_config(card("dagger", head="mlp-command"))
    assert cfg.bc.network.head == "mlp-command"


@pytest.mark.slow
def test_the_nudge_head_adds_vy_after_the_tracker_and_leaves_the_waypoint_network_as_the_control(examples, tmp_path):
    data = demos()
    control = card("pil-trajectory")
    design = card("pil-trajectory", tracker_head="lateral-nudge")
    c_cfg, c_result, c_policy, c_params, _ = train_and_reload(control, data, tmp_path)
    d_cfg, d_result, d_policy, d_params, path = train_and_reload(design, data, tmp_path)
    assert d_cfg.network.tracker_head == "lateral-nudge" and d_cfg.pure_pursuit == c_cfg.pure_pursuit
    assert any("['tracker']" in p for p in read_checkpoint_meta(path)["paths"])
    # stop-gradient at the head's inputs: the waypoint network learned exactly as the control's did
    for a, b in zip(jax.tree_util.tree_leaves(c_result.params["net"]),
                    jax.tree_util.tree_leaves({k: v for k, v in d_result.params["net"].items() if k != "tracker"})):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    x = jnp.asarray(data["obs"][:128])
    c_cmd, d_cmd = np.asarray(c_policy(c_params, x)), np.asarray(d_policy(d_params, x))
    assert np.all(c_cmd[:, 1] == 0.0)                    # Pure Pursuit's vy is hard-coded to zero
    assert np.any(d_cmd[:, 1] != 0.0)                    # the nudge
    np.testing.assert_allclose(d_cmd[:, [0, 2]], c_cmd[:, [0, 2]], atol=1e-6)  # vx, vyaw pass through
    assert np.all(np.abs(d_cmd[:, 1]) <= 0.6)
    # the head learned from the expert's vy (here a function of obs[3]): its command loss fell
    initial = trajectory.make_policy_fn(d_cfg.network, d_cfg.pure_pursuit)
    init_params = {"net": nets.make_network(d_cfg.network).init(jax.random.PRNGKey(0)),
                   "obs_norm": d_result.params["obs_norm"]}
    vy = data["action"][:128, 1]
    assert np.mean((d_cmd[:, 1] - vy) ** 2) < np.mean((np.asarray(initial(init_params, x))[:, 1] - vy) ** 2)


def test_the_controller_table_sets_pure_pursuit_and_bad_keys_are_refused():
    exp = card("pil-trajectory")
    exp = exp.model_validate({**exp.model_dump(mode="json"), "controller": {"lookahead_index": 3, "kp": 1.5}})
    pp = trainers.trainer_config(exp).pure_pursuit
    assert (pp.lookahead_index, pp.kp) == (3, 1.5) and isinstance(pp.lookahead_index, int)
    for table, match in (({"lookahead": 3}, r"controller keys \['lookahead'\] are not Pure Pursuit parameters; "
                          r"valid: \[.*'lookahead_index'"), ({"lookahead_index": 2.5}, "whole numbers"),
                         ({"lookahead_index": 12}, r"lookahead_index 12 must be in \[0, 9\]")):
        bad = exp.model_validate({**exp.model_dump(mode="json"), "controller": table})
        with pytest.raises(trainers.PipelineError, match=match):
            trainers.trainer_config(bad)


@pytest.mark.parametrize("paradigm, network, match", [
    ("pil-control", {"tracker_head": "lateral-nudge"}, "runs after the waypoint tracker of pil-trajectory"),
    ("pil-trajectory", {"head": "mlp-command"}, "its network predicts waypoints: a head after the tracker is "
                                                "network.tracker_head"),
    ("ppo", {"head": "mlp-command"}, "its actor is a Gaussian"),
    ("iql", {"head": "categorical"}, "not used by iql"),
])
def test_a_head_the_paradigm_would_ignore_is_refused(examples, paradigm, network, match):
    with pytest.raises(trainers.PipelineError, match=match):
        trainers.trainer_config(card(paradigm, **network))


def test_heads_of_the_wrong_shape_are_refused_naming_them():
    nets.PLUGIN_HEADS["two"] = (lambda key, d: {}, lambda p, core: core[..., :2])
    nets.PLUGIN_TRACKER_HEADS["flat"] = (lambda key, dims: {}, lambda p, core, obs, tracked: tracked[..., 0])
    try:
        with pytest.raises(ConfigError, match=r"action head plugin 'two' returned \(2, 2\) for core \[2, 8\]; "
                                              r"expected a command \[2, 3\]"):
            nets.make_network(nets.NetworkSpec(hidden=(8,), head="two"))
        with pytest.raises(ConfigError, match=r"tracker head plugin 'flat' returned \(2,\) for core \[2, 8\], "
                                              r"obs \[2, 75\], tracked \[2, 3\]"):
            nets.make_network(nets.NetworkSpec(hidden=(8,), head="waypoints", tracker_head="flat"))
        with pytest.raises(ConfigError, match="needs head 'waypoints'"):
            nets.NetworkSpec(hidden=(8,), tracker_head="flat").validate()
    finally:
        del nets.PLUGIN_HEADS["two"], nets.PLUGIN_TRACKER_HEADS["flat"]
    with pytest.raises(ConfigError, match="head 'two' is unknown"):
        nets.make_network(nets.NetworkSpec(hidden=(8,), head="two"))


def test_a_checkpoint_written_before_tracker_heads_existed_still_loads(tmp_path):
    """NetworkSpec gained `tracker_head`: a checkpoint whose stored spec lacks it reads it as None."""
    import json

    spec = nets.NetworkSpec(hidden=(8,))
    params = {"net": nets.make_network(spec).init(jax.random.PRNGKey(0))}
    path = tmp_path / "old.npz"
    old = {k: v for k, v in json.loads(json.dumps(nets.dataclasses.asdict(spec))).items() if k != "tracker_head"}
    save_checkpoint(path, params, kind="bc", network=old, config={}, metrics={})
    from navlab.sim.checkpoints import load_checkpoint

    assert load_checkpoint(path, params, kind="bc", network=spec).kind == "bc"
    with pytest.raises(Exception, match="tracker_head"):
        load_checkpoint(path, params, kind="bc", network=nets.dataclasses.replace(spec, tracker_head="x"))


BAD_HEADS = '''
import jax.numpy as jnp
from navlab.lab.components import register

@register("action_head", "pair")
def pair():
    return (lambda key, d: {}), (lambda p, core: core[..., :2])

@register("tracker_head", "nan-nudge")
def nan_nudge():
    return (lambda key, dims: {}), (lambda p, core, obs, tracked: tracked.at[..., 1].set(jnp.log(-tracked[..., 0])))
'''


@pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(), reason="the shape check runs only in the bubblewrap jail")
@pytest.mark.slow
def test_the_jailed_shape_check_passes_the_example_heads_and_names_each_wrong_one(tmp_path):
    (tmp_path / "ws" / "plugins").mkdir(parents=True)
    for name in ("lateral_nudge.py", "mlp_command_head.py"):
        (tmp_path / "ws" / "plugins" / name).write_text((EXAMPLES / name).read_text())
    assert plugin_check.problems(tmp_path / "ws", tmp_path / "lab") == []
    (tmp_path / "ws" / "plugins" / "bad.py").write_text(BAD_HEADS)
    [problem] = plugin_check.problems(tmp_path / "ws", tmp_path / "lab")
    assert "action head plugin 'pair' returned (2, 2) for core [2, 128]; expected a command [2, 3]" in problem
    assert "tracker head plugin 'nan-nudge' returned non-finite commands (NaN/inf)" in problem


def test_the_plugin_api_document_covers_the_heads_and_ships_their_examples():
    text = plugin_api.document()
    for needle in ("## Action head", "init(key, core_dim) -> params", "## Tracker head (pil-trajectory)",
                   "apply(params, core [..., 128], obs [..., 75], tracked [..., 3])", "### lateral_nudge.py",
                   '@register("tracker_head", "lateral-nudge"', "### mlp_command_head.py"):
        assert needle in text, needle

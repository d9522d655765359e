"""Demonstration plugins (expert layers, data transforms) reach the expert wherever it acts: the
shipped strafe-and-brake layer changes the generated labels, a layer's command is clipped to the box
and labels DAgger's relabelling, transforms are applied before the dataset is written and refused
clearly when they break its shape, and the jailed check names a wrong layer or transform."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.lab import components, plugin_check, sandbox, trainers
from navlab.lab.anchors import anchor_config
from navlab.lab.workspace import CONFIG, config_toml
from navlab.sim import datasets, expert
from navlab.sim.datasets import ROWS, apply_transforms, generate_expert_dataset, load_dataset
from navlab.sim.errors import ConfigError, DatasetError
from tests.navlab.plugin_support import examples_loaded

EXAMPLE = Path(components.__file__).parent / "examples" / "plugins" / "strafe_brake.py"


@pytest.fixture
def plugins():
    """The strafe-brake example loaded and installed as a data job does; forgotten afterwards."""
    with examples_loaded(EXAMPLE.name):
        trainers.install_plugins()
        yield


def rows(n: int = 40) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    out = {k: rng.uniform(0, 1, (n, *shape)).astype(dtype) for k, (dtype, shape) in ROWS.items()}
    return out | {"episode": np.repeat(np.arange(2), n // 2).astype(np.int64)}


@pytest.mark.slow  # ~10 s on an idle 2-core machine, 30 s under the session's load (two compiles)
def test_strafe_brake_labels_and_executes_lateral_velocity_and_a_transform_runs_before_writing(plugins, tmp_path):
    datasets.PLUGIN_DATA_TRANSFORMS["every-other"] = lambda: (lambda a, rng: {k: v[::2] for k, v in a.items()})
    m = generate_expert_dataset(2000, tmp_path, batch=16, expert_layers=[("strafe-brake", {"within": 1.0})],
                                transforms=[("every-other", {})])
    data = load_dataset(tmp_path)
    vy = data["action"][:, 1]
    assert np.count_nonzero(vy) > 0 and np.all(np.abs(vy) <= 0.6)  # the expert alone never strafes
    np.testing.assert_array_equal(data["executed"], data["action"])  # executed AND labelled
    assert m["rows_generated"] == 2000 and m["n_transitions"] == len(vy) == 1000
    assert m["expert_layers"] == [{"name": "strafe-brake", "params": {"within": 1.0}}]
    assert m["transforms"] == [{"name": "every-other", "params": {}}]


def test_a_layer_sees_the_privileged_quantities_and_its_command_is_clipped_to_the_box():
    from navlab.sim.env import make_env

    env = make_env(privileged=True)
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    wild = lambda q, command: jnp.asarray([9.0, -9.0, 9.0]) + 0 * q["nearest_dist"]  # noqa: E731
    np.testing.assert_allclose(np.asarray(jax.jit(expert.make_expert(env, layers=(wild,)))(state)), [1.5, -0.6, 1.2])
    command = jax.jit(expert.make_expert(env))(state)
    seen = jax.jit(lambda s: expert.expert_quantities(env, s, command))(state)
    assert set(seen) == set(expert.EXPERT_QUANTITIES)
    trees = np.asarray(state.episode.forest.trees)[np.asarray(state.episode.forest.mask)]
    pos = np.asarray(env.body.pose(state.body))[:2]
    clearance = np.linalg.norm(trees - pos, axis=-1).min() - env.config.tree_radius - env.config.robot_radius
    np.testing.assert_allclose(float(seen["nearest_dist"]), clearance, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(seen["command"]), np.asarray(command))


@pytest.mark.slow
def test_dagger_relabels_with_the_layered_expert():
    from navlab.sim.env import make_env
    from navlab.sim.train import dagger

    env = make_env(privileged=True)
    sideways = lambda q, command: command.at[1].set(0.25)  # noqa: E731
    collect = dagger.make_collector(env, lambda p, obs: jnp.zeros(obs.shape[:-1] + (3,)), 20, 2, (sideways,))
    _, act, alive, _ = collect(None, jax.random.PRNGKey(0), 0.0)  # β 0: the student drives, the expert labels
    np.testing.assert_allclose(np.asarray(act)[np.asarray(alive)][:, 1], 0.25)


def test_an_unknown_layer_is_refused_with_what_to_do():
    with pytest.raises(ConfigError, match=r"expert layer 'nope' is not registered.*@register\('expert_layer', 'nope'\)"):
        expert.resolve_layers([("nope", {})])


@pytest.mark.parametrize("transform, message", [
    (lambda a, rng: {k: v for k, v in a.items() if k != "pose"}, r"returned keys .* \(missing \['pose'\]"),
    (lambda a, rng: a | {"obs": a["obs"].astype(np.float64)}, r"returned 'obs' as ndarray float64 .* dtype float32"),
    (lambda a, rng: a | {"obs": a["obs"][:, :70]}, r"returned 'obs' .* rows of shape \(75,\)"),
    (lambda a, rng: a | {"t": a["t"][:5]}, r"different row counts"),
    (lambda a, rng: {k: np.repeat(v, 10, 0) for k, v in a.items()}, r"turned 40 rows into 400; keep the row count"),
    (lambda a, rng: a | {"reward": a["reward"] * np.nan}, r"NaN/inf in 'reward'"),
    (lambda a, rng: None, r"returned NoneType"),
])
def test_a_transform_that_breaks_the_dataset_is_refused_naming_it(transform, message):
    datasets.PLUGIN_DATA_TRANSFORMS["bad"] = lambda: transform
    try:
        with pytest.raises(DatasetError, match=r"data transform 'bad' .*" + message):
            apply_transforms(rows(), [("bad", {})], seed=0)
    finally:
        datasets.PLUGIN_DATA_TRANSFORMS.clear()


def _shuffle_30():
    def shuffle(arrays, rng):
        pick = rng.permutation(len(arrays["t"]))[:30]
        return {k: v[pick] for k, v in arrays.items()}
    return shuffle


def test_transforms_run_in_order_with_their_params_and_a_seeded_rng():
    datasets.PLUGIN_DATA_TRANSFORMS["scale"] = lambda by: (lambda a, rng: a | {"reward": a["reward"] * np.float32(by)})
    datasets.PLUGIN_DATA_TRANSFORMS["shuffle"] = _shuffle_30
    try:
        refs = [("scale", {"by": 2.0}), ("shuffle", {})]
        a, b, c = (apply_transforms(rows(), refs, seed=s) for s in (1, 1, 2))
        assert len(a["t"]) == 30 and all(np.array_equal(a[k], b[k]) for k in a)  # reproducible from the seed
        assert not np.array_equal(a["obs"], c["obs"])
        assert set(np.round(a["reward"] / 2, 5)) <= set(np.round(rows()["reward"], 5))  # scaled first, then picked
    finally:
        datasets.PLUGIN_DATA_TRANSFORMS.clear()


BAD = '''
import jax.numpy as jnp
from navlab.lab.components import register

@register("expert_layer", "two")
def two():
    return lambda q, command: command[:2]

@register("data_transform", "drop-pose")
def drop_pose():
    return lambda arrays, rng: {k: v for k, v in arrays.items() if k != "pose"}
'''


@pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(), reason="the shape check runs only in the bubblewrap jail")
def test_the_jailed_check_passes_the_example_layer_and_names_a_wrong_layer_and_transform(tmp_path):
    ws = tmp_path / "ws"
    (ws / "plugins").mkdir(parents=True)
    (ws / "plugins" / "strafe_brake.py").write_text(EXAMPLE.read_text())
    exp = anchor_config("pil-control", "tiny")
    good = exp.model_validate({**exp.model_dump(mode="json"), "dataset": {
        **exp.dataset.model_dump(mode="json"), "expert_layers": [{"name": "strafe-brake", "params": {"within": 0.8}}]}})
    (ws / CONFIG).write_text(config_toml(good))
    assert plugin_check.problems(ws, tmp_path / "lab") == []
    (ws / "plugins" / "bad.py").write_text(BAD)
    bad = good.model_validate({**good.model_dump(mode="json"), "dataset": {
        **good.dataset.model_dump(mode="json"), "expert_layers": [{"name": "two"}], "transforms": [{"name": "drop-pose"}]}})
    (ws / CONFIG).write_text(config_toml(bad))
    [problem] = plugin_check.problems(ws, tmp_path / "lab")
    assert "expert layer plugin 'two' (params {}) returned (2,) for one env's quantities" in problem
    assert "data transform 'drop-pose' returned keys" in problem and "(missing ['pose']" in problem


def test_a_card_with_demonstration_plugins_gets_its_own_jailed_data_job_keyed_by_its_plugin_code(tmp_path):
    from cards.lab_store import open_lab_store
    from navlab.lab.service import NavLab

    from tests.labs import new_lab

    root = new_lab(tmp_path / "lab")
    lab = NavLab(root, open_lab_store(root))
    exp = anchor_config("pil-control", "tiny")
    layered = exp.model_validate({**exp.model_dump(mode="json"), "dataset": {
        **exp.dataset.model_dump(mode="json"), "expert_layers": [{"name": "strafe-brake"}]}})
    for card, config in (("a", layered), ("b", layered), ("c", exp), ("d", exp)):
        lab.workspaces.create(card, "anchor:pil-control@tiny", config, None)
        lab.workspaces.write_file(card, "plugins/strafe_brake.py", EXAMPLE.read_text())
    lab.workspaces.write_file("b", "plugins/strafe_brake.py", EXAMPLE.read_text() + "# edited\n")
    jobs = {card: lab.queue.get(lab._dataset_job(card, lab.workspaces.config(card))) for card in "abcd"}
    assert jobs["a"].spec["workspace"] == str(lab.workspaces.path("a")) and "dataset_dir" not in jobs["a"].spec
    assert jobs["a"].spec["dataset_key"] != jobs["b"].spec["dataset_key"]  # same names, other plugin code
    assert lab.queue.get(lab._dataset_job("a", layered)).id == jobs["a"].id  # the same card reuses its job
    # without demonstration plugins the data is the anchor's, shared, and its job runs unjailed
    assert jobs["c"].id == jobs["d"].id and "workspace" not in jobs["c"].spec
    assert jobs["c"].spec["dataset_dir"].startswith(str(root / "datasets"))


def test_the_plugin_api_documents_both_kinds_with_the_quantities_and_ships_the_example():
    from navlab.lab import plugin_api

    text = plugin_api.document()
    for needle in ("## Expert layer (demonstrations)", "layer(quantities, command [3]) -> command [3]",
                   "## Data transform (demonstrations)", "| `nearest_bearing` | [] |", "| `trees_body` | [M, 2] |",
                   "### strafe_brake.py", '@register("expert_layer", "strafe-brake"'):
        assert needle in text, needle
    assert "EXPERT_QUANTITIES_TABLE" not in text

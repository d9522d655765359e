"""Workspaces (confinement, config edits, diff), the envelope check and the review gate."""

from __future__ import annotations

import os
import re

import pytest

from navlab.lab.anchors import anchor_config, parse_anchor
from navlab.lab.envelope import check
from navlab.lab.review import ReviewBook, ReviewError
from navlab.lab.workspace import MAX_FILE_BYTES, WorkspaceError, Workspaces

EVAL = "e" * 64


@pytest.fixture
def ws(tmp_path):
    spaces = Workspaces(tmp_path / "workspaces")
    spaces.create("pil-b1", "anchor:pil-control@small", anchor_config("pil-control", "small"), None)
    return spaces


def envelope(ws, card="pil-b1", pinned=EVAL):
    return check(ws.config(card), workspace=ws.path(card), anchor=anchor_config("pil-control", "small"),
                 eval_hash=EVAL, pinned_eval_hash=pinned)


def test_new_workspace_copies_the_anchor_and_diffs_against_it(ws):
    assert ws.diff("pil-b1") == []
    ws.set_config("pil-b1", {"trainer.learning_rate": 3e-4, "network.encoder": "attention"})
    assert [(d.key, d.parent, d.workspace) for d in ws.diff("pil-b1")] == [
        ("network.encoder", "mlp", "attention"), ("trainer.learning_rate", None, 3e-4)]
    assert envelope(ws).passed


def test_invalid_config_change_writes_nothing(ws):
    before = ws.content_hash("pil-b1")
    with pytest.raises(WorkspaceError, match="seeds"):
        ws.set_config("pil-b1", {"seeds": []})
    with pytest.raises(WorkspaceError, match="paradigm"):
        ws.set_config("pil-b1", {"paradigm": "telepathy"})
    with pytest.raises(WorkspaceError, match="action_noise .* must be three stds"):
        ws.set_config("pil-b1", {"dataset.action_noise": [0.3, -1.0, 0.5]})
    with pytest.raises(WorkspaceError, match="history"):
        ws.set_config("pil-b1", {"network.history": 5})
    assert ws.content_hash("pil-b1") == before


CONE = [{"name": "collision-cone", "params": {"half_angle": 0.4, "max_decel": 2}}]


def test_a_collision_cone_filter_is_a_free_choice_with_the_configs_fields(ws):
    config = ws.set_config("pil-b1", {"filters": CONE})
    assert [(f.name, f.params) for f in config.filters] == [("collision-cone", {"half_angle": 0.4, "max_decel": 2.0})]
    assert ws.config("pil-b1").filters == config.filters  # written, read back the same
    assert [d.key for d in ws.diff("pil-b1")] == ["filters"]
    assert envelope(ws).passed


@pytest.mark.parametrize("params, fragment", [
    ({"cone_deg": 30}, "has no parameter 'cone_deg'"),         # the old, typed-twice names
    ({"decel": 1.0}, "has no parameter 'decel'"),
    ({"half_angle": "wide"}, "must be a finite number"),
    ({"margin": True}, "must be a finite number"),
    ({"half_angle": 4.0}, r"half_angle 4.0 must be in \(0, 3.14159\]"),
    ({"max_decel": 0}, r"max_decel 0.0 must be in \(0, ∞\)"),
    ({"robot_radius": -0.1}, r"robot_radius -0.1 must be in \[0, 10\]"),
])
def test_a_bad_filter_parameter_is_refused_naming_the_valid_ones_and_writes_nothing(ws, params, fragment):
    before = ws.content_hash("pil-b1")
    with pytest.raises(WorkspaceError) as info:
        ws.set_config("pil-b1", {"filters": [{"name": "collision-cone", "params": params}]})
    message = str(info.value)
    assert re.search(fragment, message), message
    for name in ("half_angle", "robot_radius", "margin", "max_decel", "reaction_time"):
        assert name in message  # the valid parameters, each with its range
    assert "in (0, 3.14159]" in message and "nothing was written" in message
    assert ws.content_hash("pil-b1") == before


def test_the_registry_lists_the_filter_with_the_configs_fields():
    import dataclasses

    from navlab.lab import components
    from navlab.sim.filter_configs import FILTER_CONFIGS

    entries = {c.name: c for c in components.listing("filter") if c.source == "navlab"}
    assert set(entries) == set(FILTER_CONFIGS) == {"collision-cone"}
    for name, cls in FILTER_CONFIGS.items():
        assert list(entries[name].params) == [f.name for f in dataclasses.fields(cls)]


def test_data_noise_and_history_are_free_choices(ws):
    """The anchor's DART noise and the action-history length are free axes: changing them passes."""
    assert ws.config("pil-b1").dataset.action_noise == (0.3, 0.0, 0.5)
    ws.set_config("pil-b1", {"dataset.action_noise": [0.6, 0.2, 1.0], "network.history": 1})
    assert {d.key for d in ws.diff("pil-b1")} == {"dataset.action_noise", "network.history"}
    assert envelope(ws).passed


@pytest.mark.parametrize("stream", ["pil-control", "pil-trajectory", "iql", "dagger", "hybrid-imitation"])
def test_anchors_that_learn_from_demonstrations_get_dart_data_at_every_scale(stream):
    """On clean demonstrations the imitation anchors drift into trees (PIL trajectory 51 vs 67, DAgger
    46 vs 84 at paper scale): every anchor that generates a dataset generates the noised one."""
    for scale in ("paper", "small", "tiny"):
        assert anchor_config(stream, scale).dataset.action_noise == (0.3, 0.0, 0.5)


@pytest.mark.parametrize("path", ["../escape.py", "/etc/passwd", "plugins/../../x.py", ""])
def test_paths_outside_the_workspace_are_refused(ws, path):
    with pytest.raises(WorkspaceError):
        ws.write_file("pil-b1", path, "x")


def test_links_out_of_the_workspace_are_refused(ws, tmp_path):
    os.symlink(tmp_path, ws.path("pil-b1") / "out")
    with pytest.raises(WorkspaceError, match="outside the workspace"):
        ws.read_file("pil-b1", "out/anything")


def test_file_size_limit_and_managed_files(ws):
    with pytest.raises(WorkspaceError, match="over the"):
        ws.write_file("pil-b1", "plugins/big.py", "x" * (MAX_FILE_BYTES + 1))
    assert not (ws.path("pil-b1") / "plugins" / "big.py").exists()
    with pytest.raises(WorkspaceError, match="managed by navlab"):
        ws.write_file("pil-b1", "config.toml", "stream = 'x'")
    ws.write_file("pil-b1", "plugins/probe.py", "x = 1\n")
    assert ws.read_file("pil-b1", "plugins/probe.py") == "x = 1\n"
    assert [f.path for f in ws.files("pil-b1")] == ["config.toml", "parent.json", "plugins/probe.py"]


def test_unknown_workspace_and_anchor(ws):
    with pytest.raises(WorkspaceError, match="no workspace for card 'nope'"):
        ws.config("nope")
    with pytest.raises(WorkspaceError, match="unknown anchor"):
        parse_anchor("anchor:alchemy")
    with pytest.raises(WorkspaceError, match="already exists"):
        ws.create("pil-b1", "anchor:pil-control", anchor_config("pil-control"), None)


@pytest.mark.parametrize("change, failing", [
    ({"env.density": 0.08}, "physics_arena_obstacles"),
    ({"env.n_beams": 32}, "lidar_only_perception physics_arena_obstacles"),
    ({"dataset.density": 0.08}, "training_density"),
    ({"trainer.density_curriculum": 1}, "training_density"),
    ({"network.hidden": [256, 256]}, "core_mlp"),
    ({"dataset.transitions": 1_000_000}, "dataset_order_of_magnitude"),
    ({"seeds": [0]}, "seed_protocol"),
    ({"body": "hovercraft"}, "frozen_body"),
])
def test_each_pinned_field_changed_fails_its_check(ws, change, failing):
    if "trainer.density_curriculum" in change:
        # No trainer has this key, so set_config refuses it; the envelope still catches one written by hand.
        config = ws.config("pil-b1")
        ws.write_config("pil-b1", config.model_copy(update={"trainer": {**config.trainer, "density_curriculum": 1}}))
    else:
        ws.set_config("pil-b1", change)
    report = envelope(ws)
    assert not report.passed
    assert [c.name for c in report.failures()] == failing.split()


def test_changed_evaluation_hash_fails(ws):
    report = envelope(ws, pinned="f" * 64)
    assert [c.name for c in report.failures()] == ["evaluation_byte_identical"]


def test_plugins_touching_the_simulation_fail(ws):
    ws.write_file("pil-b1", "plugins/ok.py", "import numpy as np\nfrom navlab.lab.components import register\n")
    assert envelope(ws).passed
    ws.write_file("pil-b1", "plugins/bad.py", "from navlab.sim.env import NavEnv\nimport navlab.sim\nnavlab.sim.env = None\n")
    [failure] = envelope(ws).failures()
    assert failure.name == "plugins" and "imports navlab.sim.env" in failure.why and "assigns to navlab.sim.env" in failure.why


def test_approval_binds_to_the_content_hash(ws, tmp_path):
    book = ReviewBook(tmp_path / "navlab.db")
    assert not book.status("pil-b1", ws.content_hash("pil-b1")).approved
    book.record("pil-b1", "approve", ws.content_hash("pil-b1"), "single axis, envelope passes", "code-reviewer")
    assert book.status("pil-b1", ws.content_hash("pil-b1")).approved
    ws.write_file("pil-b1", "plugins/late.py", "y = 2\n")
    status = book.status("pil-b1", ws.content_hash("pil-b1"))
    assert not status.approved and "approval is void" in status.reason
    with pytest.raises(ReviewError, match="needs notes"):
        book.record("pil-b1", "reject", ws.content_hash("pil-b1"), "  ", "code-reviewer")

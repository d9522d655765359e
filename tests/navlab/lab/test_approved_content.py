"""What an approval covers: the configuration and every plugin file (names and bytes), nothing else."""

from __future__ import annotations

import pytest

from navlab.lab.anchors import anchor_config
from navlab.lab.review import ReviewBook
from navlab.lab.workspace import WorkspaceError, Workspaces, content_changes


@pytest.fixture
def ws(tmp_path):
    spaces = Workspaces(tmp_path / "workspaces")
    spaces.create("pil-b1", "anchor:pil-control@small", anchor_config("pil-control", "small"), None)
    spaces.write_file("pil-b1", "plugins/enc.py", "x = 1\n")
    return spaces


@pytest.mark.parametrize("edit", [
    lambda ws: ws.write_file("pil-b1", "plugins/enc.py", "x = 2\n"),           # edited
    lambda ws: ws.write_file("pil-b1", "plugins/more.py", "y = 1\n"),          # added
    lambda ws: (ws.path("pil-b1") / "plugins/enc.py").unlink(),                 # removed
    lambda ws: (ws.path("pil-b1") / "plugins/enc.py").rename(ws.path("pil-b1") / "plugins/enc2.py"),  # renamed
    lambda ws: ws.write_file("pil-b1", "plugins/data/table.json", "[1]"),       # a file a plugin may read
    lambda ws: ws.set_config("pil-b1", {"trainer.learning_rate": 3e-4}),
])
def test_every_plugin_file_and_the_config_change_the_hash(ws, edit):
    before = ws.content_hash("pil-b1")
    edit(ws)
    assert ws.content_hash("pil-b1") != before


@pytest.mark.parametrize("rel", ["probes/why.py", "notes.md", "plugins/__pycache__/enc.cpython-311.pyc",
                                 "plugins/enc.py.tmp"])
def test_what_does_not_run_in_train_or_evaluate_leaves_the_hash(ws, rel):
    before = ws.content_hash("pil-b1")
    target = ws.path("pil-b1") / rel
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(b"\x00 not approved content")
    assert ws.content_hash("pil-b1") == before


def test_importing_a_plugin_keeps_the_approval(ws, tmp_path, monkeypatch):
    # Python writes plugins/__pycache__ when a job imports a plugin; that must not void the approval.
    import importlib.util
    import sys

    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    book = ReviewBook(tmp_path / "navlab.db")
    book.record("pil-b1", "approve", ws.content_hash("pil-b1"), "ok", "code-reviewer", ws.content_manifest("pil-b1"))
    spec = importlib.util.spec_from_file_location("nodrift_test_enc", ws.path("pil-b1") / "plugins/enc.py")
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
    assert list((ws.path("pil-b1") / "plugins").rglob("*.pyc"))
    assert book.status("pil-b1", ws.content_hash("pil-b1"), ws.content_manifest("pil-b1")).approved


def test_a_void_approval_names_what_changed(ws, tmp_path):
    book = ReviewBook(tmp_path / "navlab.db")
    book.record("pil-b1", "approve", ws.content_hash("pil-b1"), "ok", "code-reviewer", ws.content_manifest("pil-b1"))
    approved = ws.content_manifest("pil-b1")
    ws.set_config("pil-b1", {"trainer.learning_rate": 3e-4})
    ws.write_file("pil-b1", "plugins/enc.py", "x = 2\n")
    ws.write_file("pil-b1", "plugins/new.py", "y = 1\n")
    now = ws.content_manifest("pil-b1")
    changes = content_changes(approved, now)
    assert [c.split(":")[0] for c in changes] == ["config trainer.learning_rate", "plugin file plugins/enc.py edited",
                                                  "plugin file plugins/new.py added"]
    status = book.status("pil-b1", ws.content_hash("pil-b1"), now)
    assert not status.approved
    assert "trainer.learning_rate" in status.reason and "plugins/enc.py edited" in status.reason
    assert "fresh review" in status.reason


def test_a_child_workspace_copies_plugins_not_probes(ws):
    ws.write_file("pil-b1", "probes/why.py", "z = 1\n")
    ws.create("pil-b2", "pil-b1", ws.config("pil-b1"), ws.path("pil-b1"))
    assert [f.path for f in ws.files("pil-b2") if f.path.startswith(("plugins", "probes"))] == ["plugins/enc.py"]


@pytest.mark.parametrize("rel", ["plugins/__pycache__/enc.cpython-311.pyc", "plugins/enc.pyc", "plugins/enc.py.tmp"])
def test_the_file_tool_writes_no_cache_the_approval_skips(ws, rel):
    with pytest.raises(WorkspaceError, match="cache or temporary name"):
        ws.write_file("pil-b1", rel, "x = 1\n")
    assert not (ws.path("pil-b1") / rel).exists()

"""Freeze, export / import round trips, snapshots opened read-only."""

import json
import sqlite3

import pytest

from kkanbu import KkanbuStore, errors as E, load_example
from kkanbu.example import example_data


def test_example_profile_shape(example):
    st = example.status()
    assert sum(st.nodes_by_type.values()) == 50 and sum(st.edges_by_type.values()) == 77
    assert st.nodes_by_type["value"] >= 15 and st.nodes_by_type["preference"] == 1
    with pytest.raises(E.ProfileExistsError, match="'example'"):
        load_example(example.store)


def test_export_import_round_trip_exact(example, tmp_path, clock):
    example.learn("Pending things survive export too.", node_type="observation")
    example.propose([{"content": "A proposal."}], source="test")
    example.correct("v-breadth", confidence=0.85, reason="a bit less sure")
    data = example.export()
    other = KkanbuStore(tmp_path / "other.db", clock=clock)
    other.import_(json.dumps(data))
    assert other.export("example") == data
    other.import_(data, name="copy")
    assert {**other.export("copy"), "profile": "example"} == data
    assert other.profile("copy").history("v-breadth").current_id is not None
    with pytest.raises(E.ProfileExistsError):
        other.import_(data)


def test_freeze_hash_counts_idempotent(example):
    a = example.freeze("before run")
    assert (a.node_count, a.edge_count) == (50, 77) and len(a.hash) == 64
    assert example.freeze().hash == a.hash  # same content, same hash
    example.learn("A new conviction.")
    b = example.freeze()
    assert b.hash != a.hash and b.node_count == 51
    with pytest.raises(sqlite3.IntegrityError, match="immutable"):
        with example.store.tx():
            example.store.conn.execute("DELETE FROM snapshots")
    assert [s.hash for s in example.store.snapshots("example")] == [a.hash, b.hash]


def test_snapshot_export_import_and_tamper(example, tmp_path):
    info = example.freeze()
    data = example.store.export_snapshot(info.hash[:10])
    path = tmp_path / "snap.json"
    path.write_text(json.dumps(data))
    fresh = KkanbuStore(":memory:")
    frozen = fresh.open_snapshot(str(path))
    assert frozen.frozen and frozen.snapshot_hash == info.hash
    assert fresh.export_snapshot(info.hash) == data
    assert frozen.export() == data
    bad = json.loads(json.dumps(data))
    bad["nodes"][0]["confidence"] = 0.01
    with pytest.raises(E.SnapshotIntegrityError, match="hash"):
        KkanbuStore(":memory:").import_(bad)
    with pytest.raises(E.UnknownSnapshotError, match="'abcdef'"):
        fresh.open_snapshot("abcdef")


LEARNING = [
    ("learn", lambda p: p.learn("x")),
    ("learn_many", lambda p: p.learn_many([{"content": "x"}])),
    ("link", lambda p: p.link("v-breadth", "v-mechanism", "supports")),
    ("ratify", lambda p: p.ratify(accept=["v-breadth"])),
    ("correct", lambda p: p.correct("v-breadth", content="y")),
    ("retract", lambda p: p.retract("v-breadth")),
    ("ingest", lambda p: p.ingest("I believe one should never tune seeds because luck.")),
    ("curious_start", lambda p: p.curious_start()),
    ("curious_reply", lambda p: p.curious_reply("s1", "because")),
    ("propose", lambda p: p.propose([{"content": "x"}], source="t")),
]


@pytest.mark.parametrize("name, call", LEARNING, ids=[n for n, _ in LEARNING])
def test_frozen_snapshot_refuses_every_learning_call(example, name, call, state_of):
    frozen = example.store.open_snapshot(example.freeze().hash)
    before = state_of(frozen)
    with pytest.raises(E.FrozenProfileError, match="frozen snapshot .* read-only"):
        call(frozen)
    assert state_of(frozen) == before


def test_frozen_snapshot_answers_and_records_hash(example):
    h = example.freeze().hash
    frozen = example.store.open_snapshot(h)
    example.learn("Live profile keeps learning after the freeze.")
    r = frozen.answer("Should we tune hyperparameters?", role="brainstormer", stream="A")
    assert r.snapshot_hash == h and r.node_ids
    entry = example.ledger()[-1]
    assert entry.snapshot_hash == h and entry.profile == "example"
    assert frozen.info().node_count == 50  # the snapshot did not move
    with pytest.raises(sqlite3.IntegrityError, match="read-only"):  # triggers, below the library
        with frozen.store.tx():
            frozen.store.conn.execute("UPDATE nodes SET confidence = 0 WHERE profile = ?",
                                      (frozen.name,))


def test_example_data_is_valid_export():
    d = example_data()
    assert d["format"] == "kkanbu-profile" and len(d["nodes"]) == 50

"""Profiles, learning, validation (every bad input leaves the graph unchanged), ratify, correct."""

import pytest

from kkanbu import KkanbuStore, errors as E
from kkanbu.validate import MAX_QUESTION_BYTES


def test_learn_assigns_ids_and_keeps_graph_in_step(store):
    p = store.of_who("ada")
    assert p.created and store.profile_names() == ["ada"]
    a = p.learn("Mechanism over score.", "Scores without reasons cannot be built on.", "value", 0.9)
    b = p.learn("Ablate before crediting.", "", "pattern", 0.8,
                edges=[{"target_id": a.nodes[0].id, "relation_type": "exemplifies", "weight": 0.7}])
    assert [a.nodes[0].id, b.nodes[0].id, b.edges[0].id] == ["n1", "n2", "e1"]
    assert b.nodes[0].status == "active" and b.nodes[0].source == "kkanbu_learn"
    g = p.graph()
    assert sorted(g.nodes) == ["n1", "n2"]
    assert [(u, v, d["relation_type"], d["weight"]) for u, v, d in g.edges(data=True)] == [
        ("n2", "n1", "exemplifies", 0.7)]
    assert p.info().revision == 2


def test_learn_many_with_batch_references(store):
    p = store.of_who("ada")
    r = p.learn_many([{"content": "A", "node_type": "value"},
                      {"content": "B", "node_type": "reasoning",
                       "edges": [{"target_id": "#0", "relation_type": "supports"}]}])
    assert [(e.source_id, e.target_id) for e in r.edges] == [("n2", "n1")]


def test_profiles_are_isolated(store):
    a, b = store.of_who("ada"), store.of_who("bob")
    a.learn("Breadth of cheap trials denoises luck.", node_type="value")
    assert b.retrieve("cheap trials luck").nodes == []
    assert b.nodes() == []


@pytest.mark.parametrize("kwargs, error", [
    ({"confidence": 1.5}, E.InvalidConfidenceError),
    ({"confidence": -0.1}, E.InvalidConfidenceError),
    ({"confidence": float("nan")}, E.InvalidConfidenceError),
    ({"confidence": True}, E.InvalidConfidenceError),
    ({"node_type": "belief"}, E.InvalidTypeError),
    ({"content": ""}, E.InvalidInputError),
    ({"content": "x" * 5000}, E.InvalidInputError),
    ({"edges": [{"target_id": "n1", "relation_type": "likes"}]}, E.InvalidTypeError),
    ({"edges": [{"target_id": "n99", "relation_type": "supports"}]}, E.UnknownNodeError),
    ({"edges": [{"target_id": "n1", "relation_type": "supports", "weight": 2}]},
     E.InvalidConfidenceError),
    ({"edges": [{"target": "n1"}]}, E.InvalidInputError),
    ({"metadata": {"effect": float("nan")}}, E.InvalidInputError),  # the store could not hash it
])
def test_bad_learn_input_raises_and_leaves_graph_unchanged(store, kwargs, error, state_of):
    p = store.of_who("ada")
    p.learn("Existing stance.", node_type="value")
    before = state_of(p)
    args = {"content": "New stance.", "why": "", "node_type": "value", "confidence": 0.8, **kwargs}
    with pytest.raises(error) as ei:
        p.learn(**args)
    assert state_of(p) == before
    assert isinstance(ei.value, E.KkanbuError)


def test_error_messages_quote_the_bad_value(store):
    p = store.of_who("ada")
    with pytest.raises(E.InvalidConfidenceError, match=r"1\.5.*\[0, 1\]"):
        p.learn("x", confidence=1.5)
    with pytest.raises(E.InvalidTypeError, match=r"'belief'.*value, reasoning"):
        p.learn("x", node_type="belief")


def test_edge_to_a_node_in_another_profile_is_refused(store, state_of):
    a, b = store.of_who("ada"), store.of_who("bob")
    b.learn("Bob's stance.")
    b.learn("Bob's second stance.")
    a.learn("Ada's stance.")
    before = state_of(a)
    with pytest.raises(E.CrossProfileEdgeError, match="'n2'.*'bob'"):
        a.learn("Ada links to Bob.", edges=[{"target_id": "n2", "relation_type": "supports"}])
    with pytest.raises(E.CrossProfileEdgeError):
        a.link("n1", "n2", "supports")
    assert state_of(a) == before


def test_unknown_profile_node_session(store):
    with pytest.raises(E.UnknownProfileError, match="'nobody'.*of_who"):
        store.profile("nobody")
    p = store.of_who("ada")
    with pytest.raises(E.UnknownNodeError, match="'n7'"):
        p.node("n7")
    with pytest.raises(E.UnknownNodeError):
        p.correct("n7", content="x")
    with pytest.raises(E.UnknownNodeError):
        p.ratify(accept=["n7"])
    with pytest.raises(E.UnknownSessionError, match="'s42'.*session_id=None"):
        p.answer("What matters?", session_id="s42")
    with pytest.raises(E.UnknownSessionError):
        p.curious_reply("s42", "an answer")
    assert store.profile_names() == ["ada"]
    assert p.status().ledger_entries == 0


def test_bad_profile_name(store):
    with pytest.raises(E.InvalidInputError, match="profile name"):
        store.of_who("../etc")


def test_questions_empty_or_too_long(example, state_of):
    before = state_of(example)
    for q in ["", "   ", "x" * (100 * 1024)]:
        with pytest.raises(E.InvalidQuestionError):
            example.answer(q)
    ok = "why " * (MAX_QUESTION_BYTES // 4)
    assert len(ok.strip().encode()) <= MAX_QUESTION_BYTES
    example.retrieve(ok)
    assert state_of(example) == before
    assert example.status().ledger_entries == 0


def test_propose_ratify_edges_follow_nodes(store):
    p = store.of_who("ada")
    base = p.learn("Mechanism over score.", node_type="value").nodes[0]
    props = p.propose([{"content": "Probe before rerun.", "node_type": "pattern",
                        "edges": [{"target_id": base.id, "relation_type": "derives_from"}]},
                       {"content": "Never trust one seed.", "node_type": "pattern",
                        "edges": [{"target_id": "#0", "relation_type": "supports"}]}],
                      source="test")
    n_a, n_b = (n.id for n in props.nodes)
    assert all(n.status == "pending" for n in props.nodes)
    assert sorted(p.graph().nodes) == [base.id]  # nothing unratified enters the graph
    assert p.retrieve("probe before rerun").nodes == []
    with pytest.raises(E.NodeStatusError, match="active, not pending"):
        p.ratify(accept=[base.id])
    with pytest.raises(E.InvalidInputError, match="both accept and reject"):
        p.ratify(accept=[n_a], reject=[n_a])
    with pytest.raises(E.InvalidConfidenceError):
        p.ratify(accept=[n_a], confidence={n_a: 1.5})
    assert p.node(n_a).status == "pending"
    r = p.ratify(accept=[n_a], reject=[n_b], confidence={n_a: 0.95})
    assert (r.activated, r.rejected) == ([n_a], [n_b])
    assert len(r.edges_activated) == 1 and len(r.edges_rejected) == 1
    assert p.node(n_a).confidence == 0.95 and p.node(n_b).status == "rejected"
    assert sorted(p.graph().nodes) == sorted([base.id, n_a])
    assert p.graph().number_of_edges() == 1


def test_correct_supersedes_and_history(store):
    p = store.of_who("ada")
    a = p.learn("Tuning is always wasteful.", "Gains vanish.", "value", 0.9).nodes[0]
    b = p.learn("Sweeps waste seeds.", node_type="reasoning",
                edges=[{"target_id": a.id, "relation_type": "supports"}]).nodes[0]
    c = p.correct(a.id, content="Tuning is usually wasteful.", confidence=0.7, reason="too strong")
    new = c.new
    assert c.old.status == "superseded" and c.old.metadata["superseded_by"] == new.id
    assert new.source == "correction" and new.metadata["supersedes"] == a.id
    assert a.id not in p.graph() and p.graph().has_edge(b.id, new.id)
    with pytest.raises(E.NodeStatusError, match=f"successor '{new.id}'"):
        p.correct(a.id, content="again")
    with pytest.raises(E.NodeStatusError, match="successor"):
        p.learn("x", edges=[{"target_id": a.id, "relation_type": "supports"}])
    h = p.history(a.id)
    assert [v.id for v in h.versions] == [a.id, new.id] and h.current_id == new.id
    assert [(e.node_id, e.event) for e in h.events] == [
        (a.id, "created"), (new.id, "created"), (a.id, "superseded"), (new.id, "supersedes")]
    p.retract(new.id, reason="no longer held")
    assert p.history(a.id).current_id is None and new.id not in p.graph()
    assert p.history(a.id).events[-1].event == "retracted"


def test_store_file_reopens_and_other_connection_sees_writes(tmp_path):
    path = tmp_path / "kkanbu.db"
    s1 = KkanbuStore(path)
    p1 = s1.of_who("ada")
    p1.learn("First.")
    assert sorted(p1.graph().nodes) == ["n1"]
    s2 = KkanbuStore(path)
    s2.profile("ada").learn("Second.")
    assert sorted(p1.graph().nodes) == ["n1", "n2"]  # rebuilt from the revision bump
    assert s1.q("PRAGMA journal_mode")[0][0] == "wal"
    s1.close(), s2.close()


def test_a_dropped_store_is_freed_with_its_cached_graphs(tmp_path):
    """The in-process graph cache must not keep a store (and its SQLite connection) alive: a server
    that opens and drops stores would otherwise leak one connection per store."""
    import gc
    import weakref

    s = KkanbuStore(tmp_path / "kkanbu.db")
    s.of_who("ada").learn("First.")
    assert sorted(s.profile("ada").graph().nodes) == ["n1"]  # the graph is cached now
    ref = weakref.ref(s)
    s.close()
    del s
    gc.collect()
    assert ref() is None

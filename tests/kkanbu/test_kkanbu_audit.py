"""The advice ledger and its contradiction check across sessions and streams."""

import json

from kkanbu import PresampledGenerator


def reply(answer, conf=0.9):
    return PresampledGenerator(json.dumps({"answer": answer, "llm_confidence": conf,
                                           "uncertainty_reasoning": ""}))


Q1 = "Should we sweep the learning rate before the next card?"
Q2 = "Is a learning rate sweep worth running before the next card?"


def test_every_answer_is_recorded(example):
    r = example.answer(Q1, role="brainstormer", stream="A")
    e = example.ledger()[-1]
    assert (e.id, e.question, e.role, e.stream, e.session_id) == (r.ledger_id, Q1, "brainstormer",
                                                                  "A", r.session_id)
    assert e.node_ids == r.node_ids and e.seed_ids == r.seed_ids and e.generator == "deterministic"
    assert (e.confidence, e.llm_confidence, e.graph_confidence) == (
        r.confidence, r.llm_confidence, r.graph_confidence)


def test_opposite_recommendations_across_streams_are_found(example):
    a = example.answer(Q1, stream="A", llm=reply("I would not run the sweep; tuning fits the setting."))
    example.answer("What makes a result real?", stream="A")
    b = example.answer(Q2, stream="B", llm=reply("Yes, I would run the sweep first."))
    f = [x for x in example.audit().findings if x.kind == "opposite_recommendation"]
    assert [(x.earlier_id, x.later_id) for x in f] == [(a.ledger_id, b.ledger_id)]
    assert f[0].cross_stream and f[0].cross_session and not f[0].snapshot_changed
    assert f[0].shared_node_ids
    assert example.audit(stream="C").findings == []


def test_opposite_stance_on_a_shared_node(example):
    a = example.answer(Q1, llm=reply(
        "In my experience gains from learning-rate sweeps rarely survive a change of seed."))
    b = example.answer(Q2, llm=reply(
        "Gains from learning-rate sweeps do not vanish with a change of seed; they survive."))
    f = [x for x in example.audit().findings if x.kind == "opposite_stance_on_node"]
    assert f and f[0].earlier_id == a.ledger_id and f[0].later_id == b.ledger_id
    assert "o-tuned-fragile" in f[0].shared_node_ids


def test_consistent_answers_give_no_finding(example):
    example.answer(Q1, llm=reply("I would not run the sweep; it fits the setting."))
    example.answer(Q2, llm=reply("I would not run it; spend the seeds on a new idea."))
    assert example.audit().findings == []


def test_opposing_grounds_from_a_challenges_edge(store):
    p = store.of_who("ada")
    a = p.learn("Breadth of cheap comparable trials beats depth.", node_type="value").nodes[0]
    b = p.learn("An expensive slow experiment is sometimes the only honest test.",
                node_type="value",
                edges=[{"target_id": a.id, "relation_type": "challenges"}]).nodes[0]
    r1 = p.answer("Should the next trial be cheap and comparable?")
    r2 = p.answer("Should the next trial be slow and expensive?")
    assert r1.seed_ids[0] == a.id and r2.seed_ids[0] == b.id
    kinds = {f.kind for f in p.audit().findings}
    assert "opposing_grounds" in kinds


def test_flagged_advice_is_listed(example):
    r = example.answer("Which text editor should the builder use?")
    assert r.flagged and r.uncertainty_reasoning.startswith("FLAGGED")
    ok = example.answer(Q1, llm=reply("I would not tune.", 0.95))
    flagged = example.audit().flagged
    assert r.ledger_id in [e.id for e in flagged] and ok.ledger_id not in [e.id for e in flagged]


def test_snapshot_change_is_reported(example):
    h1 = example.freeze().hash
    s1 = example.store.open_snapshot(h1)
    s1.answer(Q1, llm=reply("I would not run the sweep."))
    example.learn("Sometimes a learning rate sweep is needed to make a fair baseline.",
                  node_type="reasoning")
    s2 = example.store.open_snapshot(example.freeze().hash)
    s2.answer(Q2, llm=reply("Yes, I would run the sweep."))
    f = [x for x in example.audit().findings if x.kind == "opposite_recommendation"]
    assert f and f[0].snapshot_changed

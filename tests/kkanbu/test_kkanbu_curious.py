"""Curious interviews (gaps, gatekeeper, depth), distillation into pending nodes, ingest, reflect,
status, session expiry."""

import json

import pytest

from kkanbu import errors as E
from kkanbu.curious import find_gaps, gatekeeper


@pytest.mark.parametrize("q, ok", [
    ("Which editor do you prefer for writing experiment code?", False),
    ("Do you like YAML or JSON config format?", False),
    ("Which plotting library should we standardise on?", False),
    ("Tell me about your week.", False),
    ("What has to be true of a result before you believe it is real?", True),
    ("Where did your distrust of tuning first come from?", True),
])
def test_gatekeeper(q, ok):
    assert (gatekeeper(q) is None) == ok


def test_gaps_on_an_empty_and_a_thin_profile(store):
    p = store.of_who("ada")
    assert find_gaps(p)[0].kind == "empty_profile"
    p.learn("Mechanism over score.", node_type="value", confidence=0.4)
    kinds = [g.kind for g in find_gaps(p)]
    assert kinds[:2] == ["missing_type", "missing_type"]
    assert {"thin_type", "no_why", "low_confidence", "isolated"} <= set(kinds)


def test_interview_drills_deeper_then_distils_pending_nodes(example, state_of):
    t0 = example.curious_start()
    assert t0.depth == "value" and t0.question and t0.generator == "deterministic"
    before = state_of(example)
    t1 = example.curious_reply(t0.session_id, "I trust a result when it survives a density it "
                               "never saw. Otherwise it is a lookup table.")
    assert t1.depth == "identity" and "kind of researcher" in t1.question
    t2 = example.curious_reply(t0.session_id, "I want to be someone who explains, not someone "
                               "who reports numbers.")
    assert t2.depth == "formative"
    assert state_of(example)[2:] == before[2:]  # no graph change during the interview
    t3 = example.curious_reply(t0.session_id, "An early result of mine evaporated on a new seed "
                               "because the gain was tuning luck.")
    assert t3.done and len(t3.proposals) == 3
    assert all(n.status == "pending" and n.source == f"kkanbu_curious:{t0.session_id}"
               for n in t3.proposals)
    assert t3.proposals[2].why == "the gain was tuning luck"
    assert sorted(example.graph().nodes) == before[2]  # nothing unratified entered the graph
    ids = [n.id for n in t3.proposals]
    example.ratify(accept=ids[:2], reject=ids[2:])
    assert set(ids[:2]) <= set(example.graph().nodes) and ids[2] not in example.graph()
    with pytest.raises(E.InvalidInputError, match="distilled"):
        example.curious_reply(t0.session_id, "more")
    with pytest.raises(E.InvalidQuestionError):
        example.curious_start() and example.curious_reply("s1", "")


def test_gatekeeper_rejects_llm_surface_question_and_records_it(example):
    asked = []

    def complete(system, messages, max_tokens):
        asked.append(1)
        return json.dumps({"question": "Which editor do you use for your experiments?"})

    t = example.curious_start(llm=complete)
    assert len(t.rejected_questions) == 2 and len(asked) == 2  # curious_retries
    assert "surface preference" in t.rejected_questions[0].reason
    assert t.rejected_questions[0].generator == "mcp_sampling"
    assert t.generator == "deterministic" and gatekeeper(t.question) is None


def test_llm_distillation_and_fallback_on_bad_reply(example):
    good = json.dumps({"nodes": [
        {"content": "I trust extrapolation, not interpolation.", "why": "lookup tables interpolate",
         "node_type": "reasoning", "confidence": 0.8}],
        "edges": [{"source": "#0", "target": "r-interpolation", "relation_type": "refines"}]})
    t = example.curious_start()
    done = example.curious_reply(t.session_id, "Interpolation proves nothing.", finish=True,
                                 llm=lambda s, m, k: good)
    assert done.generator == "mcp_sampling" and done.proposals[0].node_type == "reasoning"
    assert done.proposal_edges[0].target_id == "r-interpolation"
    t = example.curious_start()
    bad = json.dumps({"nodes": [{"content": "x", "node_type": "belief", "confidence": 2}]})
    done = example.curious_reply(t.session_id, "Because seeds lie.", finish=True,
                                 llm=lambda s, m, k: bad)
    assert done.generator == "deterministic" and "node_type 'belief'" in done.attempts[0].error


def test_ingest_makes_pending_proposals(example, state_of):
    doc = """# Notes on evaluation
We ran the sweep on Tuesday.
I believe a policy should be judged on densities it never saw, because that is where memorisation breaks.
Whenever a score jumps I look at the rollouts first.
The table below lists runs.
"""
    before = state_of(example)
    r = example.ingest(doc, title="eval notes")
    assert r.generator == "deterministic" and len(r.nodes) == 2
    assert [n.node_type for n in r.nodes] == ["reasoning", "pattern"]
    assert r.nodes[0].why == "that is where memorisation breaks"
    assert all(n.status == "pending" for n in r.nodes)
    assert state_of(example)[2:] == before[2:]
    with pytest.raises(E.InvalidQuestionError):
        example.ingest("")
    with pytest.raises(E.InvalidQuestionError):
        example.ingest("x" * 300_000)


def test_reflect_surfaces_tensions(example):
    t = example.reflect().tensions
    edge = [x for x in t if x.kind == "edge"]
    assert {tuple(x.node_ids) for x in edge} >= {("v-patience", "v-breadth")}
    p = example.store.of_who("ada")
    p.learn("Tuning hyperparameters reveals the real capability of a method.")
    p.learn("Tuning hyperparameters never reveals the real capability of a method.")
    assert [x.kind for x in p.reflect().tensions] == ["polarity"]


def test_status_counts(example):
    example.propose([{"content": "A pending idea."}], source="t")
    example.answer("What matters?")
    st = example.status()
    assert st.nodes_by_status == {"active": 50, "pending": 1}
    assert st.pending_edge_count == 0 and len(st.pending_nodes) == 1
    assert sum(st.confidence_histogram.values()) == 50
    assert st.sessions_total == 1 and st.ledger_entries == 1 and st.frozen is False


def test_session_continuity_and_expiry_distillation(example, clock):
    r1 = example.answer("Should we tune the learning rate?")
    sid = r1.session_id
    example.answer("And how many seeds then?", session_id=sid)
    req = example.answer_request("Is one seed enough?", session_id=sid)
    assert [m["role"] for m in req.messages] == ["user", "assistant", "user", "assistant", "user"]
    example.answer("Is one seed enough?", session_id=sid)
    clock.advance(3600)
    r = example.answer("Unrelated later question about mechanisms?", session_id=sid)
    assert r.session_id != sid and "expired" in r.session_note
    assert r.distilled_sessions == [sid]
    pend = example.status().pending_nodes
    assert len(pend) == 1 and pend[0].node_type == "observation"
    assert pend[0].source == f"kkanbu_answer_session:{sid}"


# --- depth gated by the replies, operational questions refused, grounded distillation -------------
@pytest.mark.parametrize("q, caught", [
    ("What batch size do you usually use?", "batch size"),
    ("Which Python version are you on?", "version"),
    ("When do you usually run your sweeps?", "schedule"),
    ("How many seeds do you run per config?", "number"),
    ("What optimizer do you usually use?", "which thing they use"),
])
def test_gatekeeper_refuses_operational_questions_with_a_reason(q, caught):
    reason = gatekeeper(q)
    assert reason and reason.startswith("operational or factual") and caught in reason
    assert "ask what they value" in reason  # says what to ask instead


@pytest.mark.parametrize("q", [
    "Why do you distrust results that only hold at one density?",
    "What would convince you that a tuned baseline is a real result?",
    # a quoted stance may mention numbers or settings: only the asking part is judged
    "You hold that “Batch size 4096 hides instability” [p-x]. Why does that matter to you?",
])
def test_gatekeeper_passes_taste_questions(q):
    assert gatekeeper(q) is None


def test_templates_cite_the_node_they_probe(example):
    t = example.curious_start()
    assert t.gap.node_ids and all(f"[{nid}]" in t.question for nid in t.gap.node_ids)
    t1 = example.curious_reply(t.session_id, "I trust the observation more.")
    assert f"(about {t.gap.node_ids[0]})" in t1.question and gatekeeper(t1.question) is None


def test_depth_stays_at_value_while_replies_are_only_preferences(example):
    t = example.curious_start()
    t1 = example.curious_reply(t.session_id, "I prefer short runs over long ones.")
    assert (t1.depth, t1.reached) == ("value", "preference") and not t1.done
    assert "Why does that matter" in t1.question and "I prefer short runs" in t1.question
    assert t1.depth_log[-1]["cue"] == "i prefer" and "probes value" in t1.depth_log[-1]["why"]
    # turn 2, yet an identity reply: the depth follows the content, not the turn number
    t2 = example.curious_reply(t.session_id, "I'm someone who would rather explain one run "
                                             "than report ten.")
    assert (t2.depth, t2.reached) == ("formative", "identity")
    assert "reached identity" in t2.depth_log[-1]["why"]
    detail = [x["detail"] for x in example.session_turns(t.session_id) if x["speaker"] == "person"]
    assert [d["level"] for d in detail] == ["preference", "identity"]  # recorded in the session


def test_depth_moves_with_value_then_ends_at_formative(example):
    t = example.curious_start()
    t1 = example.curious_reply(t.session_id, "Nothing much to add.")
    assert (t1.depth, t1.reached) == ("value", None) and "no preference" in t1.depth_log[-1]["why"]
    t = example.curious_start()
    t1 = example.curious_reply(t.session_id, "I trust a result only when it survives a density "
                                             "it never saw.")
    assert (t1.depth, t1.reached) == ("identity", "value") and "kind of researcher" in t1.question
    # a formative reply ends the thread at turn 2 (before curious_depth = 3 replies)
    t2 = example.curious_reply(t.session_id, "I once watched a tuned gain vanish on a fresh seed.")
    assert t2.done and t2.turn == 2 and t2.reached == "formative"


def test_distilled_stance_is_pending_and_carries_the_replys_why(example):
    t = example.curious_start()
    example.curious_reply(t.session_id, "I trust a result only when it survives a density it "
                                        "never saw.")
    done = example.curious_reply(t.session_id, "I once watched a tuned gain vanish on a fresh seed.")
    first, second = done.proposals
    assert first.content == "I trust a result only when it survives a density it never saw."
    assert "I once watched a tuned gain vanish on a fresh seed" in first.why  # grounded in the reply
    assert second.node_type == "reasoning" and "tuned gain vanish" in second.why
    assert all(n.status == "pending" for n in done.proposals)
    assert not {n.id for n in done.proposals} & set(example.graph().nodes)


def test_curious_request_lets_a_server_presample_the_question(example, state_of):
    from kkanbu.curious import curious_request
    from kkanbu.llm import PresampledGenerator

    def sampled(req, text):
        return PresampledGenerator(text, request_digest=req.digest())

    q0 = "Why do you trust coverage of near-collision states more than more demonstrations?"
    t = example.curious_start(llm=sampled(curious_request(example), json.dumps({"question": q0})))
    assert (t.question, t.generator) == (q0, "mcp_sampling")
    reply = "I trust a result only when it survives a density it never saw."
    before = state_of(example)
    req = curious_request(example, t.session_id, reply)
    assert req.purpose == "curious" and "identity depth" in req.system
    assert state_of(example) == before  # building the request writes nothing
    q1 = "What does that trust say about the researcher you want to be?"
    t1 = example.curious_reply(t.session_id, reply, llm=sampled(req, json.dumps({"question": q1})))
    assert (t1.question, t1.generator, t1.depth) == (q1, "mcp_sampling", "identity")
    # a formative reply: the request is the distillation, and a stale sample is refused
    req = curious_request(example, t.session_id, "I once watched a tuned gain vanish.")
    assert req.purpose == "distill"
    stale = PresampledGenerator("{}", request_digest="0" * 64)
    done = example.curious_reply(t.session_id, "I once watched a tuned gain vanish.", llm=stale)
    assert done.done and done.generator == "deterministic" and "stale" in done.attempts[0].error

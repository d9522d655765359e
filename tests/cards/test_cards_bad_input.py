"""Every Bad-input case of issue 3: a clear error naming the rule, and the card unchanged."""

import pytest

from cards.errors import (
    AlreadyExists, CardsError, InvalidInput, OrderViolation, ProvenanceMissing, StageViolation, UnknownCard,
    UnknownStream,
)
from tests.cards.cards_helpers import PROV, planning, seed_result

ROUND = {"question": "q", "findings": [{"statement": "s", "evidence": "e"}], "interpretation": "i"}


def unchanged(store, card_id, fn, exc, *needles):
    before = [e.model_dump() for e in store.events(card_id)]
    with pytest.raises(exc) as info:
        fn()
    assert isinstance(info.value, CardsError)
    for needle in needles:
        assert needle in str(info.value), str(info.value)
    assert [e.model_dump() for e in store.events(card_id)] == before
    assert store.verify(card_id).ok
    return str(info.value)


def test_planning_after_freeze(store, frozen):
    unchanged(store, frozen, lambda: store.write_planning(frozen, motivation={"text": "retcon"}),
              StageViolation, "'frozen'", "writable only in stage 'planning'", "amend")


def test_freeze_twice_and_freeze_incomplete(store, frozen):
    unchanged(store, frozen, lambda: store.freeze(frozen), StageViolation, "irreversible")
    c = store.create_card({"stream": "ppo", "batch": 2, "title": "t"})
    unchanged(store, c.card_id, lambda: store.freeze(c.card_id), OrderViolation, "['motivation', 'design', 'expectation']")


def test_results_before_freeze(store):
    c = store.create_card({"stream": "ppo", "batch": 2, "title": "t"})
    store.write_planning(c.card_id, **planning())
    unchanged(store, c.card_id, lambda: store.record_results(c.card_id, seed_result(0, [50] * 6), provenance=PROV),
              StageViolation, "only after freeze")


@pytest.mark.parametrize("prov", [None, {"job_id": "job-1"}, PROV | {"checkpoint_hash": "not-hex"}])
def test_results_without_provenance(store, frozen, prov):
    unchanged(store, frozen, lambda: store.record_results(frozen, seed_result(0, [50] * 6), provenance=prov),
              ProvenanceMissing, "provenance")


def test_results_outside_seed_plan_or_twice(store, frozen):
    unchanged(store, frozen, lambda: store.record_results(frozen, seed_result(7, [50] * 6), provenance=PROV),
              InvalidInput, "seed 7", "[0, 1, 2]")
    store.record_results(frozen, seed_result(0, [50] * 6), provenance=PROV)
    unchanged(store, frozen, lambda: store.record_results(frozen, seed_result(0, [60] * 6), provenance=PROV),
              AlreadyExists, "seed 0")


def test_results_with_bad_sweep(store, frozen):
    bad = seed_result(0, [50] * 6)
    bad["densities"] = bad["densities"][:5]
    unchanged(store, frozen, lambda: store.record_results(frozen, bad, provenance=PROV), InvalidInput, "exactly the sweep")


def test_analysis_round_3_before_1(store, frozen):
    store.record_results(frozen, seed_result(0, [50] * 6), provenance=PROV)
    unchanged(store, frozen, lambda: store.write_analysis_round(frozen, ROUND | {"round": 3}),
              OrderViolation, "round 3", "next is round 1")
    unchanged(store, frozen, lambda: store.register(frozen, {"open_question": "q", "next_direction": "d"}),
              OrderViolation, "after all three rounds")


def test_analysis_before_results(store, frozen):
    unchanged(store, frozen, lambda: store.write_analysis_round(frozen, ROUND | {"round": 1}), StageViolation, "after results")


def test_findings_kept_apart_from_interpretation(store, frozen):
    store.record_results(frozen, seed_result(0, [50] * 6), provenance=PROV)
    unchanged(store, frozen, lambda: store.write_analysis_round(frozen, {"round": 1, "question": "q", "interpretation": "i"}),
              InvalidInput, "findings")


def test_unknown_card_and_stream(store):
    with pytest.raises(UnknownCard, match="no card 'nope'"):
        store.get("nope")
    with pytest.raises(UnknownCard):
        store.append_note("nope", {"kind": "build", "text": "x"})
    with pytest.raises(UnknownStream, match="no stream 'nope'.*known streams: \\['ppo'\\]"):
        store.create_card({"stream": "nope", "batch": 1, "title": "t"})
    with pytest.raises(UnknownStream):
        store.progression("nope")
    assert store.list_cards().items == []


@pytest.mark.parametrize("patch, needle", [
    ({"metric": "sharpe"}, "metric"),
    ({"threshold": "one point"}, "threshold"),
    ({"threshold": float("nan")}, "threshold"),
    ({"metric": "success_at_density"}, "needs 'density'"),
    ({"metric": "success_at_density", "density": 0.05}, "0.05"),
    ({"aggregation": "ci_lower", "comparator": "<"}, "ci_lower"),
    ({"reference": "matched_control"}, "control_card"),
])
def test_malformed_clause(store, patch, needle):
    c = store.create_card({"stream": "ppo", "batch": 2, "title": "t"})
    base = planning()["expectation"]
    exp = base | {"clause": base["clause"] | patch}
    msg = unchanged(store, c.card_id, lambda: store.write_planning(c.card_id, expectation=exp), InvalidInput, needle)
    assert msg.startswith("invalid Expectation: clause")


def test_megabyte_of_text(store, frozen):
    msg = unchanged(store, frozen, lambda: store.append_note(frozen, {"kind": "build", "text": "x" * 1_000_000}),
                    InvalidInput, "1000000 bytes", "65536")
    assert "text:" in msg


@pytest.mark.parametrize("text, needle", [
    (b"caf\xe9", "not valid UTF-8"),
    ("bad \udcff surrogate", "not valid UTF-8"),
    ("bell \x07 here", "control character '\\x07'"),
    ("nul \x00", "control character"),
])
def test_non_utf8_and_control_characters(store, frozen, text, needle):
    unchanged(store, frozen, lambda: store.append_note(frozen, {"kind": "build", "text": text}), InvalidInput, needle)


def test_newline_and_tab_are_fine(store, frozen):
    assert store.append_note(frozen, {"kind": "build", "text": "a\n\tb"}).text == "a\n\tb"


@pytest.mark.parametrize("bad_id", ["../etc/passwd", "a/b", "a\\b", "card.db", "", " x", "x" * 101])
def test_id_with_path_characters(store, frozen, bad_id):
    with pytest.raises(InvalidInput, match="not allowed"):
        store.get(bad_id)
    with pytest.raises(InvalidInput, match="not allowed"):
        store.create_stream({"name": bad_id, "paradigm": "x"})
    unchanged(store, frozen, lambda: store.create_card({"stream": "ppo", "batch": 3, "title": "t", "card_id": bad_id}),
              InvalidInput, "not allowed")
    assert [c.card_id for c in store.list_cards().items] == [frozen]


def test_notes_not_in_planning_and_amend_unknown_field(store, frozen):
    c = store.create_card({"stream": "ppo", "batch": 2, "title": "t"})
    unchanged(store, c.card_id, lambda: store.append_note(c.card_id, {"kind": "debug", "text": "x"}), StageViolation, "after freeze")
    unchanged(store, frozen, lambda: store.amend(frozen, {"field": "results.verdict", "corrected": "x", "reason": "r"}),
              InvalidInput, "'results.verdict'")


def test_registered_card_is_closed(store, frozen):
    store.record_results(frozen, seed_result(0, [50] * 6), provenance=PROV)
    for r in (1, 2, 3):
        store.write_analysis_round(frozen, ROUND | {"round": r})
    store.register(frozen, {"open_question": "q", "next_direction": "d"})
    unchanged(store, frozen, lambda: store.register(frozen, {"open_question": "q2", "next_direction": "d"}),
              StageViolation, "already registered")
    unchanged(store, frozen, lambda: store.record_results(frozen, seed_result(1, [50] * 6), provenance=PROV),
              StageViolation, "'registered'")


def test_no_api_sets_the_verdict(store, frozen):
    res = seed_result(0, [50] * 6) | {"verdict": "not_falsified"}
    unchanged(store, frozen, lambda: store.record_results(frozen, res, provenance=PROV), InvalidInput, "verdict")
    assert not hasattr(store, "set_verdict")

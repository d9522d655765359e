"""The research loop end to end: `nodrift demo` at tiny scale, its trace, its refusals; then the
without-kkanbu arm in the same lab up to its launch (what differs there is planning, not the jobs)."""

from __future__ import annotations

import asyncio
import json

import pytest

from cards.lab_store import open_lab_store
from kkanbu.store import KkanbuStore
from navlab.lab.jobs import JobQueue
from navlab.lab.replicates import train_seeds
from servers.consult_records import lab_citations
from servers.loop import AXES, Loop, LoopConfig
from servers.loop_text import Reference, density_deltas, failure_rates, verdict_words
from tests.servers.support import nodrift_cli

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]


class Launched(Exception):
    """Raised where the loop would wait for its first jobs."""


class UntilLaunch(Loop):
    async def wait_for(self, agent, job_ids):
        raise Launched(job_ids)


def test_demo_then_trace_then_the_other_arm_up_to_its_launch(tmp_path):
    lab = tmp_path / "lab"
    # The demo as the README runs it (seeds 2 and 3 after seed 1, as one train job), at tiny scale.
    with_arm = nodrift_cli("demo", "--lab", str(lab), "--scale", "tiny", "--arm", "with-kkanbu", timeout=1500)
    assert with_arm.returncode == 0, with_arm.stderr[-3000:]
    assert "density-success plot:" in with_arm.stdout and "nodrift audit" in with_arm.stdout
    assert "\n| density | reference S% | card S% (mean ± sd) | Δ (points) |\n" in with_arm.stdout  # a table, printed
    assert "experiment-builder -> kkanbu_answer" in with_arm.stdout  # the builder tried kkanbu and was refused
    # The without-kkanbu arm plans on its own (no consult, its own lineage) and is refused kkanbu too;
    # its jobs and analysis are the with-arm's code path with no advice (tests/servers/test_loop_text.py).
    without = UntilLaunch(LoopConfig(lab=lab.resolve(), arm="without-kkanbu", scale="tiny", replicates=False,
                                     say=lambda text: None))
    with pytest.raises((Launched, ExceptionGroup)) as stopped:  # the MCP clients' task groups wrap it
        asyncio.run(without.run())
    assert stopped.type is Launched or stopped.group_contains(Launched, depth=None), stopped.value
    assert without.record.consults == [] and len(without.record.cards) == 1

    store = open_lab_store(lab)
    cards = [c for c in store.list_cards(stream="pil-control").items if c.card_id != "pil-control-anchor"]
    assert [c.arm for c in cards] == ["with-kkanbu", "without-kkanbu"]
    # the arms are independent runs: without advice, the second arm's first card takes the first
    # candidate axis even though the first arm's card may have tried it already
    assert store.get(cards[1].card_id).design.axis.name == AXES["pil-control"][0][0]
    note = store.list_stream_notes("pil-control")[-1]
    assert note.text.endswith("Without kkanbu, the search stops after one round.")
    assert store.get_proposal(store.get(cards[1].card_id).header.proposal_id).consult_id is None
    for summary in cards[:1]:
        card = store.get(summary.card_id)
        assert card.stage == "registered" and len(card.analysis) == 3 and card.results.seeds
        assert store.get_proposal(card.header.proposal_id).consult_id is not None
        assert sorted(r.seed for r in card.results.seeds) == [0, 1, 2]  # seed 1, then its replicates
        # every probe ran on the checkpoint of the seed it names (a train job may hold several seeds)
        probes = [j for j in JobQueue(lab).list(card_id=card.card_id, limit=200)[0] if j.kind == "diagnose"]
        assert len(probes) == 3
        for probe in probes:
            assert probe.spec["seed"] in train_seeds(JobQueue(lab).get(probe.spec["train_job"]).spec)
        assert_card_reads_as_its_numbers(card, store)
    assert store.verify().ok

    trace = nodrift_cli("trace", cards[0].card_id, "--lab", str(lab))
    assert trace.returncode == 0, trace.stderr
    for step in ("1. kkanbu consult kkanbu-", "2. proposal", "3. card", "4. job", "5. results seed 0",
                 "6. analysis round 3", "7. open question"):
        assert step in trace.stdout, step

    audit = json.loads(nodrift_cli("audit", "--lab", str(lab), "--json", "--outcome", "refused").stdout)
    refused = {(r["role"], r["tool"], r["arm"]) for r in audit}
    assert ("experiment-builder", "kkanbu_answer", "with-kkanbu") in refused
    assert ("experiment-builder", "kkanbu_answer", "without-kkanbu") in refused

    # The scripted roles take kkanbu's top-ranked option, and the audit can tell: every design and
    # probe consult the cards cite was followed, or favoured no option.
    cited, _ = lab_citations(lab)
    with KkanbuStore(lab / "kkanbu.db") as kk:
        ups = kk.profile("example").audit(citations=cited).follow_ups
    chosen = [u for u in ups if u.role in ("brainstormer", "mechanism-analyzer") and "register" not in u.cited_by[0]]
    assert len(chosen) == 4 and {u.card_id for u in chosen} == {cards[0].card_id}
    assert all(u.followed in ("followed", "no_recommendation") for u in chosen), chosen

def assert_card_reads_as_its_numbers(card, store):
    """The clause is the CI rule; the narrative's table holds this card's deltas against the anchor; the
    analysis is tables and readings, kkanbu only quoted as advice; the open question names the axis."""
    clause = card.expectation.clause
    assert (clause.aggregation, clause.reference) == ("ci_lower", "anchor")
    assert "reference from 1 seed; its seed spread is unknown" in clause.prose
    anchor = store.get_stream("pil-control").anchor
    assert anchor.seeds == 1 and "seed spread is unknown" in anchor.note
    seeds = [s.model_dump() for s in card.results.seeds]
    anchor_card = store.get("pil-control-anchor")
    ref = Reference("anchor", "anchor", dict(anchor.profile),
                    failures=failure_rates([s.model_dump() for s in anchor_card.results.seeds]))
    for row in density_deltas(seeds, ref):
        spread = f" ± {row['sd']:.1f}" if len(seeds) > 1 else " (1 seed)"
        assert f"| {row['density']:g} | {row['reference']:.1f} | {row['mean']:.1f}{spread} | {row['delta']:+.1f} |" \
            in card.results.narrative
    assert verdict_words(card.results.verdict.model_dump()) in card.results.narrative
    for rnd in card.analysis:
        assert rnd.findings[0].evidence.startswith("| ") and "{" not in rnd.findings[0].evidence
        reading = rnd.interpretation.split("\n\n")[0]
        assert "kkanbu" not in reading
        assert ("kkanbu (ledger " in rnd.interpretation) == (rnd.consult_id is not None)
    question = card.register_turn.open_question
    assert card.design.axis.name in question and "kkanbu" not in question

"""`nodrift ablation` at CI scale: both arms, two streams, one batch, tiny, scripted — killed (SIGTERM) while
the first anchor's job runs, re-run to a graceful stop after the first arm's first batch, resumed, then
reported; the report's JSON holds the numbers the two labs' records imply. Each stream's anchor is measured
once, in the with-kkanbu lab; the without-kkanbu lab's record copies it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from cards.lab_store import open_lab_store
from navlab.lab.jobs import JobQueue
from tests.servers.support import ROOT, nodrift_cli
from tests.servers.test_loop_stop import children

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

STREAMS = ("pil-control", "iql")
RUN = ("--streams", ",".join(STREAMS), "--batches", "1", "--scale", "tiny", "--no-replicates", "--agents", "scripted")


def test_a_tiny_ablation_stops_resumes_and_reports_what_its_records_say(tmp_path):
    root = tmp_path / "ablation"
    root.mkdir()
    anchor_lab = root / "with-kkanbu"
    stopped = sigterm_during_the_first_anchor_job(root, anchor_lab)

    (root / "STOP").touch()  # the graceful stop: checked after each arm's batch
    first = nodrift_cli("ablation", "--lab", str(root), *RUN, timeout=1500)
    assert first.returncode == 0, first.stderr[-3000:]
    plan = json.loads(first.stdout)
    assert plan["stopped"] and [(r["stream"], r["arm"], r["batch"]) for r in plan["runs"]] == [
        ("pil-control", "with-kkanbu", 1)]
    assert not (root / "without-kkanbu" / "cards.db").exists() or not open_lab_store(
        root / "without-kkanbu").list_cards().items  # the second arm has not started
    # the anchor card the SIGTERM interrupted was continued, not recreated: each stopped job relaunched
    # unchanged after its debug note, every job of the card succeeded
    assert "continues the unfinished anchor card" in first.stderr
    notes = {n.job_id: n.text for n in open_lab_store(anchor_lab).get("pil-control-anchor").results.debug_notes}
    jobs = JobQueue(anchor_lab).list(card_id="pil-control-anchor")[0]
    assert {j.state for j in jobs} == {"succeeded"}
    for job_id in stopped:
        assert "stopped" in notes[job_id] and "relaunched unchanged" in notes[job_id]
    assert max(j.attempts for j in jobs if j.id in stopped) == 2  # the job the stop ended ran again

    (root / "STOP").unlink()
    second = nodrift_cli("ablation", "--lab", str(root), *RUN, timeout=1500)
    assert second.returncode == 0, second.stderr[-3000:]
    plan = json.loads(second.stdout)
    assert "stopped" not in plan  # resumed: only the batches left ran
    assert [(r["stream"], r["arm"], r["batch"]) for r in plan["runs"]] == [
        (s, arm, 1) for s in STREAMS for arm in ("with-kkanbu", "without-kkanbu")]

    labs = {arm: root / arm for arm in ("with-kkanbu", "without-kkanbu")}
    stores = {arm: open_lab_store(lab) for arm, lab in labs.items()}
    for stream in STREAMS:
        # measured once, by the with-kkanbu arm; the without-kkanbu lab has no anchor card, only the copy
        assert plan["anchors"][stream]["identical"] and plan["anchors"][stream]["measured_by"] == ["with-kkanbu"]
        measured, copied = (stores[arm].get_stream(stream).anchor for arm in labs)
        assert stores["with-kkanbu"].get(f"{stream}-anchor").results.seeds
        assert f"{stream}-anchor" not in {c.card_id for c in stores["without-kkanbu"].list_cards(stream=stream).items}
        assert copied.card_id == measured.card_id == f"{stream}-anchor" and copied.failures == measured.failures
        assert copied.profile == measured.profile and str(labs["with-kkanbu"]) in copied.note

    out = tmp_path / "report"
    done = nodrift_cli("ablation", "report", str(labs["with-kkanbu"]), str(labs["without-kkanbu"]), "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "ablation-report.json").read_text())
    assert report["envelope_audit"]["violations"] == [] and report["envelope_audit"]["cards_audited"] == 4
    references = {}
    for arm, store in stores.items():
        beaten, gaps = 0, []
        for stream in STREAMS:
            cards = [store.get(c.card_id) for c in store.list_cards(stream=stream).items
                     if c.card_id != f"{stream}-anchor"]
            assert [c.header.arm for c in cards] == [arm]  # each lab holds its own arm's cards only
            [card] = cards
            [row] = [r for r in report["arms"][arm]["cards"] if r["stream"] == stream]
            assert row["card"] == card.card_id and row["stage"] == "registered" == card.stage
            assert row["composite_mean"] == pytest.approx(card.results.statistics.composite.mean)
            assert row["verdict"] == card.results.verdict.verdict
            # seed 1 of 3 (--no-replicates): the card awaits seeds, so it counts apart from completed verdicts
            assert row["seeds_complete"] is False and row["verdict"] == "inconclusive"
            references.setdefault(stream, set()).add(card.results.verdict.reference_value)
            anchor = store.get_stream(stream).anchor.composite
            beaten += card.results.statistics.composite.mean > anchor
            consult = store.get_proposal(card.header.proposal_id).consult_id
            assert (consult is not None) == (arm == "with-kkanbu")
            sweeps = card.results.sweeps
            [gap] = [g for g in report["arms"][arm]["search_report_gap"]["cards"] if g["card"] == card.card_id]
            assert sweeps.sweep == "report" and gap["gap"] == pytest.approx(sweeps.gap)
            assert (gap["search_composite"], gap["report_composite"]) == pytest.approx(
                (sweeps.search_composite_mean, sweeps.report_composite_mean))
            gaps.append(sweeps.gap)
        assert (report["arms"][arm]["verdicts"]["awaiting_seeds"], report["arms"][arm]["verdicts"]["completed"]) == (2, 0)
        assert report["arms"][arm]["scoreboard"]["streams_beaten_by_mean"] == beaten
        assert report["arms"][arm]["scoreboard"]["streams_beaten_by_student_t"] == 0  # one seed: no t interval
        assert report["arms"][arm]["design_authorship"]["share"] == (1.0 if arm == "with-kkanbu" else 0.0)
        assert report["arms"][arm]["search_report_gap"]["mean_gap"] == pytest.approx(sum(gaps) / len(gaps))
    assert all(len(values) == 1 for values in references.values()), references  # both arms, the same reference
    assert report["arms"]["with-kkanbu"]["design_authorship"]["stances"]  # the consult's stances, via the ledger
    assert report["arms"]["with-kkanbu"]["advice_audit"]["consults"] > 0
    assert report["arms"]["without-kkanbu"]["advice_audit"] is None
    page = (out / "ablation-report.html").read_text()
    assert "data:image/png;base64," in page and "Envelope audit" in page and "Search–report gap" in page


def sigterm_during_the_first_anchor_job(root, anchor_lab) -> list[str]:
    """Start the ablation, SIGTERM it while the first anchor's first job runs; the failed or cancelled jobs."""
    run = subprocess.Popen([sys.executable, "-m", "servers.cli", "ablation", "--lab", str(root), *RUN], cwd=ROOT,
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline, job = time.monotonic() + 300, None
        while job is None and time.monotonic() < deadline and run.poll() is None:
            worker = next((p for p, cmd in children(run.pid) if "navlab.lab.jobs.worker" in cmd), None)
            job = next((p for p, _ in children(worker)), None) if worker else None
            time.sleep(0.2)
        assert job is not None, f"the ablation never ran a job: {run.poll()} {run.stderr.read()[-2000:]}"
        run.send_signal(signal.SIGTERM)
        assert run.wait(timeout=60) == 130
    finally:
        if run.poll() is None:
            run.kill()
    assert open_lab_store(anchor_lab).get_stream("pil-control").anchor is None  # stopped before it was set
    stopped = [j.id for j in JobQueue(anchor_lab).list(card_id="pil-control-anchor")[0]
               if j.state in ("failed", "cancelled")]
    assert stopped, "the stop left no failed job to relaunch"
    return stopped

"""A loop stopped (SIGTERM) while its stream's anchor card runs continues that card when it is run again:
the stopped jobs get a debug note and are relaunched unchanged, and the anchor is set (real lab, worker, jobs)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from cards.lab_store import open_lab_store
from navlab.lab.jobs import JobQueue
from tests.labs import new_lab
from tests.servers.support import ROOT, nodrift_cli
from tests.servers.test_loop_stop import children

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

# --batches 0: the anchor step only (no card follows it)
LOOP = ("loop", "--stream", "pil-control", "--arm", "without-kkanbu", "--scale", "tiny", "--no-replicates",
        "--batches", "0")


def test_a_loop_stopped_while_its_anchor_runs_continues_the_anchor_card_when_run_again(tmp_path):
    lab = new_lab(tmp_path / "lab")
    loop = subprocess.Popen([sys.executable, "-m", "servers.cli", *LOOP, "--lab", str(lab)], cwd=ROOT,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline, job = time.monotonic() + 180, None
        while job is None and time.monotonic() < deadline and loop.poll() is None:
            worker = next((p for p, cmd in children(loop.pid) if "navlab.lab.jobs.worker" in cmd), None)
            job = next((p for p, _ in children(worker)), None) if worker else None  # the anchor's first job
            time.sleep(0.2)
        assert job is not None, f"the loop never ran a job: {loop.poll()} {loop.stderr.read()[-2000:]}"
        loop.send_signal(signal.SIGTERM)
        assert loop.wait(timeout=60) == 130
    finally:
        if loop.poll() is None:
            loop.kill()
    store = open_lab_store(lab)
    assert store.get_stream("pil-control").anchor is None  # stopped before the anchor was set
    stopped = [j.id for j in JobQueue(lab).list(card_id="pil-control-anchor")[0] if j.state in ("failed", "cancelled")]
    assert stopped, "the stop left no failed job to relaunch"

    again = nodrift_cli(*LOOP, "--lab", str(lab), timeout=400)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "continues the unfinished anchor card" in again.stderr
    anchor = store.get_stream("pil-control").anchor
    card = store.get("pil-control-anchor")
    assert anchor is not None and anchor.card_id == "pil-control-anchor" and anchor.failures
    assert anchor.composite == pytest.approx(card.results.statistics.composite.mean)
    jobs = JobQueue(lab).list(card_id="pil-control-anchor")[0]
    assert {j.state for j in jobs} == {"succeeded"} and len(jobs) == len({j.id for j in jobs})
    notes = {n.job_id: n.text for n in card.results.debug_notes}
    for job_id in stopped:  # each relaunched unchanged, after its note
        assert "stopped" in notes[job_id] and "relaunched unchanged" in notes[job_id]
    assert max(j.attempts for j in jobs if j.id in stopped) == 2  # the job the stop ended ran again

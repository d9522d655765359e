"""A launch cut short is completed, and a dead worker's job is reaped, by the navlab server itself.

The server is a real subprocess over stdio; the crash is the test hook `NODRIFT_TEST_CRASH_AFTER_FREEZE`
(inert unless set), which exits the process right after the freeze, as a kill at that point would.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import anyio
import pytest
from mcp import Client, StdioServerParameters

import tests.navlab.lab.jobs.handlers  # noqa: F401  (registers the test job kinds)
from cards.lab_store import open_lab_store
from navlab.lab.jobs import JobQueue
from navlab.lab.launches import CRASH_AFTER_FREEZE_ENV
from navlab.lab.processes import child_env
from tests.servers.support import ROOT
from tests.servers.test_navlab_server import with_workspace

pytestmark = pytest.mark.anyio
CARD = "pil-control-b1"


def navlab_stdio(lab, role, **env):
    return StdioServerParameters(command=sys.executable, cwd=str(ROOT),
                                 args=["-m", "servers.cli", "serve", "navlab", "--role", role, "--lab", str(lab)],
                                 env={**os.environ, "PYTHONPATH": str(ROOT), **env})


async def approved_card(lab):
    roles, card = await with_workspace(lab)
    await roles.ok("code-reviewer", "nav_review", card_id=card, decision="approve", notes="anchor copy; passes")
    return roles


def jobs_of(lab):
    return JobQueue(lab).list(card_id=CARD, limit=100)[0]


async def test_a_server_killed_right_after_the_freeze_completes_the_launch_when_it_starts_again(lab):
    await approved_card(lab)
    with pytest.raises(ExceptionGroup) as died:  # the server dies mid-call: the client sees its connection end
        with anyio.fail_after(120):
            async with Client(navlab_stdio(lab, "maintainer", **{CRASH_AFTER_FREEZE_ENV: "1"})) as client:
                await client.call_tool("nav_launch", {"card_id": CARD})
    assert "Connection closed" in repr(died.value), died.value
    card = open_lab_store(lab).get(CARD)
    assert card.stage == "frozen" and card.launches == [] and jobs_of(lab) == []  # the half-done launch

    async with Client(navlab_stdio(lab, "maintainer")) as client:  # start-up completes it
        queued = (await client.call_tool("nav_queue", {"card_id": CARD})).structured_content
        again = await client.call_tool("nav_launch", {"card_id": CARD})
    assert [j["kind"] for j in reversed(queued["jobs"])] == ["generate-data", "train", "evaluate"]
    card = open_lab_store(lab).get(CARD)
    assert card.stage == "running"
    assert sorted(launch.job_id for launch in card.launches) == sorted(j["id"] for j in queued["jobs"])
    assert all(j["spec"]["card_planning_hash"] == card.planning_hash for j in queued["jobs"])
    assert sum("review: approved by code-reviewer" in n.text for n in card.results.build_notes) == 1
    assert again.is_error and "is in stage 'running'" in again.content[0].text  # launched once, not twice

    async with Client(navlab_stdio(lab, "maintainer")) as client:  # a second start-up changes nothing
        await client.call_tool("nav_queue", {})
    assert len(jobs_of(lab)) == 3 and len(open_lab_store(lab).get(CARD).launches) == 3


async def test_nav_launch_completes_a_card_frozen_without_jobs(lab):
    """What today's half-done launches left: a frozen card, no jobs, and no record of a launch begun."""
    roles = await approved_card(lab)
    open_lab_store(lab).freeze(CARD)
    launched = await roles.ok("maintainer", "nav_launch", card_id=CARD)
    assert [j["kind"] for j in launched["jobs"]] == ["generate-data", "train", "evaluate"]
    assert open_lab_store(lab).get(CARD).stage == "running"


def raw_state(lab, job_id):
    """The job's state as navlab.db holds it, read without the queue (whose reads reap)."""
    with sqlite3.connect(lab / "navlab.db") as conn:
        return conn.execute("SELECT state, error FROM jobs WHERE id = ?", (job_id,)).fetchone()


async def test_a_sigkilled_workers_job_is_reaped_by_the_server_with_no_tool_called(lab):
    job = JobQueue(lab).submit("test-sleep", {"seconds": 120})
    async with Client(navlab_stdio(lab, "maintainer")) as client:
        worker = subprocess.Popen([sys.executable, "-m", "navlab.lab.jobs.worker", str(lab), "--max-jobs", "1"],
                                  cwd=lab, env=child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        with anyio.fail_after(60):
            while raw_state(lab, job.id)[0] != "running":
                await anyio.sleep(0.05)
        worker.send_signal(signal.SIGKILL)
        worker.wait(timeout=10)
        killed = time.monotonic()
        with anyio.fail_after(10):  # the server's reaper, unprompted
            while raw_state(lab, job.id)[0] == "running":
                await anyio.sleep(0.1)
        reaped_in = time.monotonic() - killed
        status = (await client.call_tool("nav_job_status", {"job_id": job.id})).structured_content
    state, error = raw_state(lab, job.id)
    assert state == "failed" and "died" in error and reaped_in < 5, (state, reaped_in)
    assert status["state"] == "failed"


def test_the_queues_own_reads_reap_a_dead_workers_job(tmp_path):
    queue = JobQueue(tmp_path)
    job = queue.submit("test-sleep", {"seconds": 120})
    worker = subprocess.Popen([sys.executable, "-m", "navlab.lab.jobs.worker", str(tmp_path), "--max-jobs", "1"],
                              cwd=tmp_path, env=child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while raw_state(tmp_path, job.id)[0] != "running" and time.monotonic() < deadline:
        time.sleep(0.05)
    worker.send_signal(signal.SIGKILL)
    worker.wait(timeout=10)
    time.sleep(1.1)  # past the queue's reap throttle
    [listed], _ = queue.list()  # no reap() called: listing is enough
    assert listed.state == "failed" and "died" in listed.error


async def test_a_launch_cut_after_its_jobs_is_completed_without_submitting_them_twice(lab):
    """Killed between the jobs (navlab.db) and their launch records (cards.db): the launch (what nav_launch
    calls; a server's start-up would complete it first) records them."""
    from cards.lab_store import open_lab_store
    from navlab.lab.service import NavLab

    await approved_card(lab)
    nav = NavLab(lab, open_lab_store(lab))
    config = nav.workspaces.config(CARD)
    nav.launches.begin(CARD)
    card = nav.cards.freeze(CARD)
    submitted = nav._launch_jobs(CARD, config, [0], card.planning_hash, card.head_hash)
    assert nav.cards.get(CARD).launches == []  # the cut: jobs queued, none recorded on the card
    launched = nav.launch(CARD)
    assert [j.id for j in launched.jobs] == submitted and len(jobs_of(lab)) == 3
    assert sorted(x.job_id for x in open_lab_store(lab).get(CARD).launches) == sorted(submitted)
    assert nav.launches.get(CARD) is None  # the journal row is closed

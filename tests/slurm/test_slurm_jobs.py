"""The SLURM backend against a real single-node SLURM, with the queue's tiny test jobs: an array of a
card's three seeds, cancel, a job killed on the node, slurmd stopped mid-job, a node failure requeued
once, a dead worker's job scancelled, and a submission SLURM refuses (the job stays queued)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import tests.navlab.lab.jobs.handlers  # noqa: F401  (registers the test kinds)
from navlab.lab import sandbox
from navlab.lab.jobs import JobQueue
from tests.servers.test_navlab_server import Roles
from tests.slurm.support import NODE, scontrol, slurm_worker, wait_for

pytestmark = pytest.mark.anyio


def running_on_node(queue: JobQueue, job_id: str) -> bool:
    job = queue.get(job_id)
    return job.state == "running" and job.progress.message == "started sleeping"


def squeue_state(task_id: str) -> str:
    return subprocess.run(["squeue", "-h", "--states=all", "-j", task_id, "-o", "%T"], capture_output=True,
                          text=True, timeout=30).stdout.strip()


async def test_a_cards_three_seeds_run_as_one_array_job(slurm_lab):
    queue = JobQueue(slurm_lab)
    jobs = [queue.submit("test-count", {"n": 3, "seed": seed}, card_id="c-1") for seed in (0, 1, 2)]
    with slurm_worker(slurm_lab):
        for job in jobs:
            wait_for(lambda j=job: queue.get(j.id).slurm_state == "COMPLETED", 90)
    page = await Roles(slurm_lab, "auto").ok("maintainer", "nav_queue", card_id="c-1")
    ids = sorted(j["slurm_job_id"] for j in page["jobs"])
    base = ids[0].split("_")[0]
    assert ids == [f"{base}_0", f"{base}_1", f"{base}_2"], ids  # one SLURM job, three array tasks
    for j in page["jobs"]:
        assert j["result"] == {"total": 6} and j["backend"] == "slurm" and j["node"] == NODE
        assert j["progress"]["message"] == "counted 3" and j["slurm_state"] == "COMPLETED"
        assert "progress 100.0%" in queue.tail(j["id"])  # each task's log in its own run directory


async def test_cancel_scancels_the_slurm_job(slurm_lab):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 120}, card_id="c-1")
    with slurm_worker(slurm_lab):
        wait_for(lambda: running_on_node(queue, job.id), 60)
        task = queue.get(job.id).slurm_job_id
        cancelled = await Roles(slurm_lab, "auto").ok("maintainer", "nav_job_cancel", job_id=job.id)
        assert cancelled["cancel_requested"]
        wait_for(lambda: queue.get(job.id).state == "cancelled", 30)
        wait_for(lambda: squeue_state(task) == "CANCELLED", 30)
    assert "scancelled" in queue.get(job.id).error


def test_a_job_killed_on_the_node_fails_with_the_schedulers_reason(slurm_lab):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 120}, card_id="c-1")
    with slurm_worker(slurm_lab):
        wait_for(lambda: running_on_node(queue, job.id), 60)
        task = queue.get(job.id).slurm_job_id
        subprocess.run(["scancel", "--signal=KILL", task], check=True, timeout=30)
        wait_for(lambda: queue.get(job.id).state == "failed", 60)
    error = queue.get(job.id).error
    # SLURM 22.05 ends a job whose every step got SIGKILL as CANCELLED (exit code 0:15): the reason says so.
    assert f"SLURM job {task} ended CANCELLED" in error and "killed by signal" in error, error
    assert "cancelled in SLURM, not through navlab" in error
    assert f"on node {NODE}" in error and "without the job recording a result" in error


@pytest.mark.slow
def test_a_job_outlives_slurmd_stopped_and_restarted(slurm_lab, slurm_cluster):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 8}, card_id="c-1")
    with slurm_worker(slurm_lab):
        wait_for(lambda: running_on_node(queue, job.id), 60)
        pid = int((slurm_cluster / "slurmd.pid").read_text())
        os.kill(pid, signal.SIGTERM)
        wait_for(lambda: not os.path.exists(f"/proc/{pid}"), 30)
        assert queue.get(job.id).state == "running"  # nothing concluded while the node's daemon is away
        subprocess.run(["slurmd", "-f", os.environ["SLURM_CONF"]], check=True, timeout=30)
        wait_for(lambda: queue.get(job.id).state in ("succeeded", "failed"), 90)
    done = queue.get(job.id)
    assert done.state == "succeeded" and done.result == {"slept": 8}, done.error


@pytest.mark.slow
def test_a_node_failure_requeues_the_job_once(slurm_lab):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 3}, card_id="c-1")
    node = NODE
    with slurm_worker(slurm_lab):
        wait_for(lambda: running_on_node(queue, job.id), 60)
        first = queue.get(job.id).slurm_job_id
        try:
            node_fails(node)
            wait_for(lambda: queue.get(job.id).requeues == 1, 60)
        finally:
            node_back(node)
        wait_for(lambda: queue.get(job.id).state in ("succeeded", "failed"), 90)
    done = queue.get(job.id)
    assert done.state == "succeeded" and done.requeues == 1 and done.slurm_job_id != first, done


def node_fails(node: str) -> None:
    scontrol("update", f"NodeName={node}", "State=DOWN", "Reason=nodrift-test-node-failure")


def node_back(node: str) -> None:
    # The node may be back already: slurmd re-registers it (ReturnToService=2).
    subprocess.run(["scontrol", "update", f"NodeName={node}", "State=RESUME"], capture_output=True, timeout=30)
    wait_for(lambda: any(s in scontrol("show", "node", node) for s in ("State=IDLE", "State=MIXED")), 60)


def test_a_second_node_failure_fails_the_job_with_the_reason(slurm_lab):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 120}, card_id="c-1")
    with slurm_worker(slurm_lab):
        for round_no in (0, 1):
            wait_for(lambda r=round_no: running_on_node(queue, job.id) and queue.get(job.id).requeues == r, 60)
            try:
                node_fails(NODE)
                wait_for(lambda r=round_no: queue.get(job.id).requeues > r or queue.get(job.id).state == "failed", 60)
            finally:
                node_back(NODE)
    done = queue.get(job.id)
    assert done.state == "failed" and done.requeues == 1, done
    assert "ended NODE_FAIL on node" in done.error and "requeued once already" in done.error, done.error


@pytest.mark.slow
def test_a_job_the_scheduler_lost_does_not_stay_running(slurm_lab, slurm_cluster):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 120}, card_id="c-1")
    conf = os.environ["SLURM_CONF"]
    with slurm_worker(slurm_lab):
        wait_for(lambda: running_on_node(queue, job.id), 60)
        task = queue.get(job.id).slurm_job_id
        pid = int((slurm_cluster / "slurmctld.pid").read_text())
        os.kill(pid, signal.SIGTERM)
        wait_for(lambda: not os.path.exists(f"/proc/{pid}"), 30)
        subprocess.run(["slurmctld", "-c", "-f", conf], check=True, timeout=30)  # -c: a clean start, every job lost
        wait_for(lambda: queue.get(job.id).state != "running", 60)
    done = queue.get(job.id)
    assert done.state == "failed" and f"SLURM lost job {task}" in done.error, done.error
    wait_for(lambda: any(s in scontrol("show", "node", NODE) for s in ("State=IDLE", "State=MIXED")), 60)


def test_a_dead_workers_slurm_job_is_failed_and_scancelled_by_the_reaper(slurm_lab):
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-sleep", {"seconds": 120}, card_id="c-1")
    with slurm_worker(slurm_lab) as worker:
        wait_for(lambda: running_on_node(queue, job.id), 60)
        task = queue.get(job.id).slurm_job_id
        worker.send_signal(signal.SIGKILL)
        worker.wait(timeout=10)
        wait_for(lambda: queue.get(job.id).state == "failed", 10)  # reads reap
        wait_for(lambda: squeue_state(task) == "CANCELLED", 30)
    assert "died" in queue.get(job.id).error


def test_a_submission_slurm_refuses_leaves_the_job_queued(slurm_lab):
    (slurm_lab / "navlab.toml").write_text(
        '[jobs]\nbackend = "slurm"\n\n[jobs.slurm]\ncpus = 1\ngpus = 0\nmem = "1G"\npoll_s = 0.5\n'
        'extra = ["--gres=nosuchthing:1"]\n')
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-count", {"n": 1}, card_id="c-1")
    with slurm_worker(slurm_lab):
        wait_for(lambda: "not submitted to SLURM" in (queue.get(job.id).progress.message or ""), 30)
    kept = queue.get(job.id)
    assert kept.state == "queued" and kept.attempts == 0 and kept.slurm_job_id is None
    assert "sbatch refused" in kept.progress.message and "tried again" in kept.progress.message


def test_serve_with_an_unknown_partition_says_so_at_start_up(slurm_lab):
    (slurm_lab / "navlab.toml").write_text('[jobs]\nbackend = "slurm"\n\n[jobs.slurm]\npartition = "nosuch"\n')
    from tests.servers.support import nodrift_cli

    done = nodrift_cli("serve", "navlab", "--lab", str(slurm_lab), "--role", "maintainer", timeout=60)
    assert done.returncode == 2 and "unknown SLURM partition 'nosuch'" in done.stderr, done.stderr
    assert "this cluster has: debug" in done.stderr


@pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(), reason=f"bubblewrap ({sandbox.BWRAP}) is not installed")
def test_plugin_code_runs_in_the_same_sandbox_on_the_node(slurm_lab):
    import tests.navlab.lab.sandbox_handlers  # noqa: F401  (registers the plugin-job kind)

    workspace = slurm_lab / "workspaces" / "c-1"
    (workspace / "plugins").mkdir(parents=True)
    (workspace / "plugins" / "p.py").write_text("import os\nWHERE = os.getcwd()\n")
    (workspace / "plugins" / "q.py").write_text(f"try:\n    open({str(slurm_lab / 'cards.db')!r}, 'rb')\n"
                                                "    READ = True\nexcept OSError:\n    READ = False\n"
                                                "assert not READ, 'the lab is visible in the jail'\n")
    queue = JobQueue(slurm_lab)
    job = queue.submit("plugin-job", {"workspace": str(workspace), "card_id": "c-1"}, card_id="c-1")
    with slurm_worker(slurm_lab):
        wait_for(lambda: queue.get(job.id).slurm_state == "COMPLETED", 90)
    done = queue.get(job.id)
    assert done.state == "succeeded", (done.error, queue.tail(job.id, 40))
    assert done.result == {"loaded": ["p.py", "q.py"]} and done.progress.message == "loaded 2 plugins"
    assert [(a.kind, Path(a.path).name) for a in done.artefacts] == [("text", "out.txt")]
    assert "unjailed" not in done.spec and not (slurm_lab / "runs" / job.id / "jail-events.jsonl").is_symlink()


async def dashboard(lab: Path) -> str:
    from mcp import Client

    from servers.app import ServerConfig
    from servers.cli import build_server

    server = build_server("navlab", ServerConfig.create(lab=lab, role="maintainer"))
    async with Client(server.mcp) as client:
        return (await client.read_resource("navlab://dashboard")).contents[0].text


async def test_a_job_pending_in_slurm_is_queued_and_a_dead_workers_goes_back_to_the_queue(slurm_lab):
    (slurm_lab / "navlab.toml").write_text(  # the job may begin only in ten minutes: it stays PENDING
        '[jobs]\nbackend = "slurm"\n\n[jobs.slurm]\ncpus = 1\ngpus = 0\nmem = "1G"\npoll_s = 0.5\n'
        'extra = ["--begin=now+600"]\n')
    queue = JobQueue(slurm_lab)
    job = queue.submit("test-count", {"n": 1}, card_id="c-1")
    with slurm_worker(slurm_lab) as worker:
        wait_for(lambda: queue.get(job.id).progress.message == "waiting in SLURM (BeginTime)", 30)
        pending = queue.get(job.id)
        assert pending.state == "queued" and pending.backend == "slurm" and pending.node is None
        assert pending.slurm_state == "PENDING" and pending.queue_wait_s >= 0
        text = await dashboard(slurm_lab)
        assert "## Waiting in SLURM" in text and f"SLURM {pending.slurm_job_id} PENDING" in text, text
        worker.send_signal(signal.SIGKILL)
        worker.wait(timeout=10)
        wait_for(lambda: queue.get(job.id).slurm_job_id is None, 30)  # reaped: queued as it was
        wait_for(lambda: squeue_state(pending.slurm_job_id) == "CANCELLED", 30)
    back = queue.get(job.id)
    assert back.state == "queued" and back.attempts == 0 and "queued again" in back.progress.message


@pytest.mark.slow  # a server over stdio, its worker, a SLURM job: ~10 s, ~25 s on a loaded machine
async def test_serve_navlab_with_the_slurm_backend_runs_jobs_on_slurm(slurm_lab):
    """`nodrift serve navlab --backend slurm` (the lab's navlab.toml says local): its embedded worker submits."""
    from mcp import Client, StdioServerParameters

    from tests.servers.support import ROOT

    (slurm_lab / "navlab.toml").write_text('[jobs]\nbackend = "local"\n\n[jobs.slurm]\ncpus = 1\ngpus = 0\n'
                                           'mem = "1G"\npoll_s = 0.5\n')
    job = JobQueue(slurm_lab).submit("test-count", {"n": 2}, card_id="c-1")
    server = StdioServerParameters(command=sys.executable, cwd=str(ROOT), env={**os.environ, "PYTHONPATH": str(ROOT)},
                                   args=["-m", "servers.cli", "serve", "navlab", "--backend", "slurm", "--role",
                                         "maintainer", "--lab", str(slurm_lab)])
    async with Client(server) as client:
        done = (await client.call_tool("nav_job_status", {"job_id": job.id, "wait_s": 60})).structured_content
    assert done["state"] == "succeeded" and done["backend"] == "slurm" and done["slurm_job_id"], done
    assert done["node"] == NODE and done["result"] == {"total": 3}

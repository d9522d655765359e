"""Stopping `nodrift demo` stops what it started: no job worker or job process outlives it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from navlab.lab.jobs import JobQueue
from tests.servers.support import ROOT


def children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of the live processes whose parent is `pid`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append((int(entry.name), cmd))
    return found


def alive(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0]) != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.slow
def test_a_signalled_demo_stops_its_worker_and_the_running_job(tmp_path, sig):
    demo = subprocess.Popen([sys.executable, "-m", "servers.cli", "demo", "--lab", str(tmp_path / "lab"),
                             "--scale", "tiny", "--no-replicates"], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline, worker, job = time.monotonic() + 120, None, None
        while job is None and time.monotonic() < deadline and demo.poll() is None:
            worker = next((p for p, cmd in children(demo.pid) if "navlab.lab.jobs.worker" in cmd), None)
            job = next((p for p, _ in children(worker)), None) if worker else None  # the anchor's job
            time.sleep(0.2)
        assert job is not None, f"the demo never ran a job: {demo.poll()} {demo.stderr.read()[-2000:]}"
        demo.send_signal(sig)
        assert demo.wait(timeout=60) == 130
    finally:
        if demo.poll() is None:
            demo.kill()
    assert not alive(worker) and not alive(job), "the demo left its worker or job running"
    jobs, _ = JobQueue(tmp_path / "lab").list()
    assert "running" not in {j.state for j in jobs}
    assert any(j.state == "failed" and "stopped before the job ended" in j.error for j in jobs)  # for a relaunch


STOPPED_RUN = """
import asyncio, os, signal, sys, time
from servers import loop

loop.STOP_GRACE_S = 0.5

async def main():
    with loop.stop_on_signals(lambda: (print("stuck", file=sys.stderr, flush=True), os._exit(130))):
        os.kill(os.getpid(), signal.SIGTERM)
        try:
            await asyncio.sleep(60)
        except asyncio.CancelledError:
            time.sleep(float(sys.argv[1]))  # the clean-up, blocking as a server that does not close
            raise

try:
    asyncio.run(main())
except asyncio.CancelledError:
    time.sleep(1)  # past the grace: a watchdog left running would fire here
    sys.exit(3)
"""


@pytest.mark.parametrize("cleanup_s, code, stuck", [(0.0, 3, False), (60.0, 130, True)])
def test_a_stop_whose_clean_up_hangs_still_ends(cleanup_s, code, stuck):
    """SIGTERM cancels the run; a clean-up that finishes ends it with no watchdog left, one that hangs is
    cut off after the grace period by `on_stuck` (the loop's stops its worker and exits 130: `Loop.stuck`)."""
    t = time.monotonic()
    done = subprocess.run([sys.executable, "-c", STOPPED_RUN, str(cleanup_s)], cwd=ROOT, capture_output=True,
                          text=True, timeout=30, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == code, done.stderr[-2000:]
    assert ("stuck" in done.stderr) == stuck
    assert time.monotonic() - t < 20

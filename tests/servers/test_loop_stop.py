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

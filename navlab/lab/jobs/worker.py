"""The worker loop: claim a job, run it in its own process group, watch it, record the end.

A backend decides how a job's process is started; `LocalBackend` starts it on this machine (a
cluster scheduler can implement the same three methods later). On a machine with several GPUs,
give each worker its own device: the job's process then sees only that one.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Protocol

from navlab.lab.jobs.queue import Job, JobQueue
from navlab.lab.processes import child_env, die_with_parent
from navlab.sim.cli_style import ArgumentParser

log = logging.getLogger("navlab.worker")


class Backend(Protocol):
    def start(self, job: Job, lab_root: Path, log_path: Path, device: str | None) -> object: ...
    def poll(self, handle: object) -> int | None: ...
    def stop(self, handle: object, grace_s: float) -> None: ...


class LocalBackend:
    """Each job a `python -m navlab.lab.jobs.runner` child in a new session (its own process group)."""

    def start(self, job: Job, lab_root: Path, log_path: Path, device: str | None) -> subprocess.Popen:
        env = child_env(**({"CUDA_VISIBLE_DEVICES": device} if device is not None else {}))
        log_path.parent.mkdir(parents=True, exist_ok=True)
        # The job runs in its run directory (the log's folder): whatever it writes stays in the lab.
        with open(log_path, "ab") as out:
            return subprocess.Popen([sys.executable, "-m", "navlab.lab.jobs.runner", str(lab_root), job.id],
                                    stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    cwd=log_path.parent,
                                    start_new_session=True, preexec_fn=die_with_parent)

    def poll(self, handle: subprocess.Popen) -> int | None:
        return handle.poll()

    def stop(self, handle: subprocess.Popen, grace_s: float = 5.0) -> None:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(handle.pid, sig)
            except ProcessLookupError:
                return
            try:
                handle.wait(timeout=grace_s)
                return
            except subprocess.TimeoutExpired:
                continue


class Worker:
    """Runs jobs of one lab until stopped. `Worker(lab).run()`; `run(max_jobs=1)` for one job."""

    def __init__(self, lab_root: str | Path, *, name: str | None = None, device: str | None = None,
                 backend: Backend | None = None, poll_s: float = 0.2, heartbeat_s: float = 1.0):
        self.lab_root = Path(lab_root).resolve()
        self.queue = JobQueue(self.lab_root)
        self.name = name or f"worker-{os.getpid()}"
        self.device = device
        self.backend = backend or LocalBackend()
        self.poll_s = poll_s
        self.heartbeat_s = heartbeat_s
        self.stopping = threading.Event()

    def run(self, *, max_jobs: int | None = None, idle_exit_s: float | None = None) -> int:
        """Claim and run jobs; returns how many ran. Stops on `stopping`, `max_jobs` or idleness."""
        done, idle_since = 0, time.monotonic()
        while not self.stopping.is_set() and (max_jobs is None or done < max_jobs):
            self.queue.reap()
            job = self.queue.claim(self.name, os.getpid(), self.device)
            if job is None:
                if idle_exit_s is not None and time.monotonic() - idle_since > idle_exit_s:
                    break
                self.stopping.wait(self.poll_s)
                continue
            self._run_one(job)
            done += 1
            idle_since = time.monotonic()
        return done

    def _run_one(self, job: Job) -> None:
        log.info("%s runs %s (%s)", self.name, job.id, job.kind)
        handle = self.backend.start(job, self.lab_root, self.queue.log_path(job.id), self.device)
        last_beat = 0.0
        while True:
            code = self.backend.poll(handle)
            if code is not None:
                break
            if time.monotonic() - last_beat >= self.heartbeat_s:
                last_beat = time.monotonic()
                if self.queue.heartbeat(job.id, os.getpid()):
                    self.backend.stop(handle, 5.0)
                    self.queue.finish(job.id, "cancelled", error="cancelled while running; its process group ended")
                    log.info("%s cancelled %s", self.name, job.id)
                    return
            if self.stopping.wait(self.poll_s):
                self.backend.stop(handle, 5.0)
                self.queue.finish(job.id, "failed", error=f"worker {self.name} stopped before the job ended; relaunch")
                return
        # The runner records success or failure itself; this catches a process that died without it.
        self.queue.finish(job.id, "failed", error=f"job process exited with code {code} without recording a result "
                                                  f"(killed, or out of memory?); see the job log")


def add_worker_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a worker (``python -m navlab.lab.jobs.worker`` and ``nodrift worker``)."""
    p.add_argument("--device", metavar="ID", help="the GPU this worker's jobs see, as CUDA_VISIBLE_DEVICES "
                                                  "(default: every device this process sees)")
    p.add_argument("--max-jobs", type=int, metavar="N", help="exit after running this many jobs (default: no limit)")
    p.add_argument("--idle-exit", type=float, metavar="S",
                   help="exit after this many seconds with no queued job (default: wait for jobs forever)")


def worker_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m navlab.lab.jobs.worker",
                       description="Run the queued navlab jobs of a lab, each in its own process group, until "
                                   "stopped (SIGTERM ends the running job and fails it for a relaunch).")
    p.add_argument("lab", help="the lab directory whose job queue to serve")
    add_worker_arguments(p)
    return p


def run_worker(lab_root: str | Path, args: argparse.Namespace) -> int:
    """Run a worker on ``lab_root`` with the options of :func:`add_worker_arguments`."""
    logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    worker = Worker(lab_root, device=args.device)
    signal.signal(signal.SIGTERM, lambda *_: worker.stopping.set())
    worker.run(max_jobs=args.max_jobs, idle_exit_s=args.idle_exit)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m navlab.lab.jobs.worker LAB [--device D] [--max-jobs N] [--idle-exit S]``."""
    args = worker_parser().parse_args(argv)
    return run_worker(args.lab, args)


if __name__ == "__main__":
    sys.exit(main())

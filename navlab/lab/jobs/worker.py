"""The worker loop: claim a job, run it in its own process group, watch it, record the end.

A backend decides how a job's process is started; `LocalBackend` starts it on this machine. The
SLURM backend (`navlab.lab.jobs.slurm_worker`) is a worker of its own: it follows many jobs at once
and submits a card's seeds as one array job, each running this module's job entry point on a node. On a machine with several GPUs,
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

from navlab.lab import launcher, report_sweep, sandbox
from navlab.lab.jobs.queue import Job, JobQueue
from navlab.lab.jobs.jailing import EventReader, JailPlan, jail_plan
from navlab.lab.processes import child_env
from navlab.sim.cli_style import ArgumentParser

log = logging.getLogger("navlab.worker")


class Backend(Protocol):
    def start(self, job: Job, lab_root: Path, log_path: Path, device: str | None,
              jail: JailPlan | None = None) -> object: ...
    def poll(self, handle: object) -> int | None: ...
    def stop(self, handle: object, grace_s: float) -> None: ...


class LocalBackend:
    """Each job a `python -m navlab.lab.jobs.runner` child in a new session (its own process group).
    A job that imports workspace code runs in the sandbox (`navlab.lab.sandbox`), reporting to files."""

    def start(self, job: Job, lab_root: Path, log_path: Path, device: str | None,
              jail: JailPlan | None = None) -> subprocess.Popen:
        env = child_env(**({"CUDA_VISIBLE_DEVICES": device} if device is not None else {}))
        log_path.parent.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, "-m", "navlab.lab.jobs.runner", str(lab_root), job.id]
        limits = None
        if jail is not None:
            run_dir = log_path.parent
            argv = sandbox.command([sys.executable, "-m", "navlab.lab.jobs.runner", "--jailed", str(run_dir)],
                                   writable=run_dir, readable=jail.readable, hide=[lab_root])
            limits = sandbox.rlimits(jail.limits)
        # The job runs in its run directory (the log's folder): whatever it writes stays in the lab.
        # Never through a link: an earlier jailed attempt may have planted one to a file of its choosing.
        fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        with os.fdopen(fd, "ab") as out:
            if jail is not None:
                sandbox.give_to_jail(log_path.parent)
            return launcher.popen(argv, limits=limits, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                  env=env, cwd=log_path.parent, start_new_session=True)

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
                 backend: Backend | None = None, poll_s: float = 0.2, heartbeat_s: float = 1.0,
                 job_timeout_s: float | None = None):
        self.lab_root = Path(lab_root).resolve()
        self.queue = JobQueue(self.lab_root)
        self.name = name or f"worker-{os.getpid()}"
        self.device = device
        self.backend = backend or LocalBackend()
        self.poll_s = poll_s
        self.heartbeat_s = heartbeat_s
        self.job_timeout_s = job_timeout_s  # a jailed job's wall clock, unless its spec says timeout_s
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

    def _jail_plan(self, job: Job) -> JailPlan | None | str:
        """None: an ordinary job; a plan: jail it; a string: it must not start (why)."""
        return jail_plan(self.queue, self.lab_root, job, self.job_timeout_s, self.name)

    def _run_one(self, job: Job) -> None:
        log.info("%s runs %s (%s)", self.name, job.id, job.kind)
        plan = self._jail_plan(job)
        if isinstance(plan, str):
            self.queue.finish(job.id, "failed", error=plan)
            log.error("%s refused %s: %s", self.name, job.id, plan)
            return
        try:
            self._watch(job, plan)
        finally:
            if plan is not None:  # the jail is gone; what it left must not lead the lab's readers elsewhere
                sandbox.seal(self.queue.runs / job.id)
                # a runner that never started leaves the handed-in report seed behind
                (self.queue.runs / job.id / report_sweep.HANDED_FILE).unlink(missing_ok=True)

    def _watch(self, job: Job, plan: JailPlan | None) -> None:
        log_path = self.queue.log_path(job.id)
        handle = (self.backend.start(job, self.lab_root, log_path, self.device, plan) if plan is not None
                  else self.backend.start(job, self.lab_root, log_path, self.device))
        events = EventReader(self.queue, job, log_path.parent) if plan is not None else None
        started, last_beat = time.monotonic(), 0.0
        while True:
            code = self.backend.poll(handle)
            if events is not None:
                events.read()
            if code is not None:
                break
            if plan is not None and plan.timeout_s and time.monotonic() - started > plan.timeout_s:
                self.backend.stop(handle, 2.0)
                events.read()
                self.queue.finish(job.id, "failed", error=f"killed by the sandbox: it ran past its wall-clock limit "
                                                          f"of {plan.timeout_s:g} s (spec timeout_s)")
                return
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
        if events is not None and events.finish is not None:
            events.record_finish()
            return
        why = sandbox.ended_why(code, plan.limits) if plan is not None else None
        # The runner records success or failure itself; this catches a process that died without it.
        self.queue.finish(job.id, "failed", error=f"job process {why or f'exited with code {code}'} without "
                                                  f"recording a result (killed, or out of memory?); see the job log")


def add_worker_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a worker (``python -m navlab.lab.jobs.worker`` and ``nodrift worker``)."""
    p.add_argument("--device", metavar="ID", help="the GPU this worker's jobs see, as CUDA_VISIBLE_DEVICES "
                                                  "(default: every device this process sees)")
    p.add_argument("--max-jobs", type=int, metavar="N", help="exit after running this many jobs (default: no limit)")
    p.add_argument("--idle-exit", type=float, metavar="S",
                   help="exit after this many seconds with no queued job (default: wait for jobs forever)")
    p.add_argument("--backend", choices=["local", "slurm"],
                   help="where jobs run: local (processes of this machine) or slurm (one SLURM job each, submitted "
                        "with sbatch; settings in the lab's navlab.toml [jobs.slurm]); default: navlab.toml [jobs] "
                        "backend, else local")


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
    from navlab.lab.jobs import slurm

    if slurm.backend_of(Path(lab_root), getattr(args, "backend", None)) == "slurm":
        from navlab.lab.jobs.slurm_worker import SlurmWorker

        settings = slurm.load_settings(Path(lab_root))
        slurm.Scheduler(settings).check()  # a misconfiguration is said at start-up, before any job is claimed
        worker: Worker | SlurmWorker = SlurmWorker(lab_root, settings=settings)
    else:
        worker = Worker(lab_root, device=args.device)
    signal.signal(signal.SIGTERM, lambda *_: worker.stopping.set())
    worker.run(max_jobs=args.max_jobs, idle_exit_s=args.idle_exit)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m navlab.lab.jobs.worker LAB [--device D] [--max-jobs N] [--idle-exit S]``."""
    args = worker_parser().parse_args(argv)
    from navlab.lab.jobs.slurm import SlurmError

    try:
        return run_worker(args.lab, args)
    except SlurmError as exc:  # a misconfigured cluster: the reason, not a traceback
        print(f"navlab worker: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

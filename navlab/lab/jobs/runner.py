"""The process one job runs in: ``python -m navlab.lab.jobs.runner LAB JOB_ID``.

Its stdout and stderr are the job's log file. It calls the job's handler and records the outcome;
a handler's exception fails the job with its message, the traceback stays in the log.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navlab.lab.jobs.errors import JobStateError
from navlab.lab.jobs.handlers import load
from navlab.lab.jobs.queue import Job, JobQueue
from navlab.sim.cli_style import ArgumentParser


@dataclass
class JobContext:
    """What a handler gets: its job, a run folder, and ways to report progress and artefacts."""

    queue: JobQueue
    job: Job
    run_dir: Path
    lab_root: Path
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("navlab.job"))
    _started: float = field(default_factory=time.monotonic)

    @property
    def spec(self) -> dict[str, Any]:
        return self.job.spec

    def progress(self, fraction: float, message: str | None = None, rate: float | None = None) -> None:
        """Report progress in [0, 1]; the ETA is extrapolated from the time since start."""
        elapsed = time.monotonic() - self._started
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else None
        self.queue.report_progress(self.job.id, fraction, message, rate, eta)
        self.log.info("progress %.1f%% %s", 100 * fraction, message or "")

    def artefact(self, path: str | Path, kind: str) -> None:
        self.queue.add_artefact(self.job.id, Path(path), kind)

    def result_of(self, job_id: str) -> dict[str, Any]:
        """The result of a job this one depends on; refused unless that job succeeded."""
        job = self.queue.get(job_id)
        if job.state != "succeeded" or not job.result:
            raise JobStateError(f"job {job_id} is {job.state}; job {self.job.id} needs its result — relaunch "
                                f"{job_id} first")
        return job.result


def run(lab_root: Path, job_id: str) -> int:
    queue = JobQueue(lab_root)
    job = queue.get(job_id)
    ctx = JobContext(queue=queue, job=job, run_dir=queue.runs / job_id, lab_root=lab_root)
    ctx.log.info("job %s (%s), attempt %d, spec %s", job.id, job.kind, job.attempts, job.spec)
    try:
        result = load(queue.target(job_id))(ctx)
    except Exception as exc:
        traceback.print_exc()
        queue.finish(job_id, "failed", error=f"{type(exc).__name__}: {exc} (traceback in the job log)")
        return 1
    queue.finish(job_id, "succeeded", result=result if isinstance(result, dict) else {"value": result})
    ctx.log.info("job %s succeeded", job_id)
    return 0


def runner_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m navlab.lab.jobs.runner",
                       description="Run one claimed job of a lab in this process and record its outcome "
                                   "(a worker starts it; its output is the job's log).")
    p.add_argument("lab", type=Path, help="the lab directory holding the job queue")
    p.add_argument("job_id", help="the id of the job to run")
    return p


def main(argv: list[str] | None = None) -> int:
    args = runner_parser().parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    return run(args.lab, args.job_id)


if __name__ == "__main__":
    sys.exit(main())

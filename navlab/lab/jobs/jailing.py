"""What jailing a job takes, shared by the local and the SLURM worker: which jobs import workspace code
(`plugin_code_of`), the plan of their sandbox (`jail_plan`: what they may read, their limits, the
job file handed in), and the reader of what they report back to files (`EventReader`)."""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navlab.lab import report_sweep, sandbox
from navlab.lab.jobs.queue import Job, JobQueue
from navlab.lab.jobs.runner import EVENTS_FILE, JOB_FILE
from navlab.lab.replicates import seed_result
from navlab.sim.errors import NavlabError

log = logging.getLogger("navlab.worker")


@dataclass
class JailPlan:
    """How a jailed job runs: what it may read (all else of the lab hidden), its limits, its wall clock."""

    readable: list[Path]
    limits: sandbox.Limits
    timeout_s: float | None


def plugin_code_of(job: Job, lab_root: Path) -> list[Path]:
    """The workspace code a job would import: its workspace's plugins, and for a diagnose job the toolkit."""
    files = []
    if job.spec.get("workspace"):
        files += sorted((Path(job.spec["workspace"]) / "plugins").glob("*.py"))
    if job.kind == "diagnose":
        files += sorted((lab_root / "toolkit").glob("*.py"))
    return files


def jail_plan(queue: JobQueue, lab_root: Path, job: Job, job_timeout_s: float | None = None,
              worker: str = "worker") -> JailPlan | None | str:
    """None: an ordinary job; a plan: jail it; a string: it must not start (why)."""
    code = plugin_code_of(job, lab_root)
    if not code:
        return None
    problem = sandbox.jail_problem()
    if problem is not None:
        if not sandbox.unjailed_allowed():
            return (f"job {job.id} imports workspace code ({', '.join(p.name for p in code)}), which runs only "
                    f"in the sandbox, and the sandbox is not available: {problem}")
        queue.merge_spec(job.id, {"unjailed": f"ran WITHOUT the sandbox ({sandbox.ALLOW_UNJAILED_ENV}=1 "
                                                   f"set by the operator): {problem}"})
        log.warning("%s runs %s UNJAILED (operator switch): %s", worker, job.id, problem)
        return None
    readable = [lab_root / "toolkit"] if job.kind == "diagnose" else []
    if job.spec.get("workspace"):
        readable.append(Path(job.spec["workspace"]))
    frozen = Path((job.spec.get("frozen") or {}).get("checkpoint") or "")
    if frozen.is_file():  # an inference-time card's checkpoint: a file of another card's job, no dependency
        readable.append(frozen)
    dependencies: dict[str, dict[str, Any]] = {}
    for dep in job.depends_on:
        done = queue.get(dep)
        dependencies[dep] = {"state": done.state, "result": done.result}
        # What a dependency produced (a dataset folder, a checkpoint) is readable, nothing else of it; of a
        # train job of several seeds, this job's seed's checkpoint (`navlab.lab.replicates`).
        produced = done.result or {}
        if done.kind == "train" and "per_seed" in produced:
            try:
                produced = seed_result(produced, job.spec.get("seed"))
            except NavlabError as exc:
                return f"job {job.id} cannot read its train job {dep}'s checkpoint: {exc}"
        for value in produced.values():
            if isinstance(value, str) and Path(value).is_relative_to(lab_root) and Path(value).exists():
                readable.append(Path(value))
    run_dir = queue.runs / job.id
    sandbox.seal(run_dir)  # what an earlier attempt left: no links, the worker's again
    (run_dir / EVENTS_FILE).unlink(missing_ok=True)
    (run_dir / JOB_FILE).unlink(missing_ok=True)
    handed: dict[str, Any] = {}
    if job.kind == "diagnose":
        from navlab.lab.toolkit import Toolkit

        handed["toolkit"] = [e.model_dump() for e in Toolkit(lab_root).list("promoted")]
    if job.kind == "evaluate":  # the report sweep's seed, never in the spec (navlab.lab.report_sweep)
        report_sweep.hand_in(lab_root, run_dir)
    (run_dir / JOB_FILE).write_text(json.dumps({**handed, "job": job.model_dump(mode="json"),
                                                "target": queue.target(job.id),
                                                "dependencies": dependencies, "lab_root": str(lab_root)},
                                               default=str))
    timeout = job.spec.get("timeout_s") or job_timeout_s
    return JailPlan(readable=readable, limits=sandbox.job_limits(), timeout_s=timeout)


class EventReader:
    """Records what a jailed job reported in its run directory, as it comes: only files inside that
    directory become artefacts, and results go into the job's own card, whatever the job claims."""

    def __init__(self, queue: JobQueue, job: Job, run_dir: Path):
        self.queue, self.job, self.run_dir = queue, job, run_dir.resolve()
        self.offset, self.finish = 0, None

    def read(self) -> None:
        try:  # never through a link the job planted: the worker would read a file of its choosing
            fd = os.open(self.run_dir / EVENTS_FILE, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            return
        with os.fdopen(fd, "rb") as fh:
            fh.seek(self.offset)
            chunk = fh.read(16 * 2**20)
        end = chunk.rfind(b"\n") + 1  # only whole lines; the rest waits for the next read
        self.offset += end
        for line in chunk[:end].splitlines():
            try:
                self._apply(json.loads(line))
            except Exception as exc:  # a jailed job's garbage must not stop the worker
                log.warning("job %s: ignored a report it wrote (%s: %s)", self.job.id, type(exc).__name__, exc)

    def _apply(self, event: dict) -> None:
        if "progress" in event:
            fraction, message, rate, eta = event["progress"]
            self.queue.report_progress(self.job.id, float(fraction), None if message is None else str(message)[:500],
                                       None if rate is None else float(rate), None if eta is None else float(eta))
        elif "artefact" in event:
            path, kind = Path(event["artefact"][0]).resolve(), str(event["artefact"][1])
            if self.run_dir not in path.parents or not path.is_file():
                raise ValueError(f"artefact {path} is not a file inside the run directory {self.run_dir}")
            self.queue.add_artefact(self.job.id, path, kind)
        elif "results" in event:
            if not self.job.card_id:
                raise ValueError("results from a job that belongs to no card")
            from cards.lab_store import open_lab_store
            from navlab.lab.jobs.bindings import record_bound_results

            provenance = {**event["provenance"], "job_id": self.job.id}
            record_bound_results(self.queue, open_lab_store(self.queue.root), self.job.id, self.job.card_id,
                                 event["results"], provenance)
        elif "finish" in event:
            self.finish = event

    def record_finish(self) -> None:
        state = self.finish["finish"] if self.finish["finish"] in ("succeeded", "failed") else "failed"
        result = self.finish.get("result")
        self.queue.finish(self.job.id, state, result=result if isinstance(result, dict) else None,
                          error=None if state == "succeeded" else str(self.finish.get("error"))[:2000])

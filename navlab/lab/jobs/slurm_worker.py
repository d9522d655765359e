"""The SLURM worker: claims the lab's ready jobs, submits them with sbatch, follows them to the end.

One worker serves the whole cluster (``nodrift worker --backend slurm``, or embedded by ``nodrift
serve navlab --backend slurm``). Ready jobs of one card and kind claimed together — a card's staged
seeds — go as one array job. A submitted job is queued in navlab while SLURM holds it pending (its
worker keeps the lease, so no one else claims it) and running from the moment its own process starts
on a node (`task_main`, the batch script's first step, which then runs the local worker's entry
point: `navlab.lab.jobs.runner`, or the sandbox around it). What the job records — progress, results,
artefacts, its end — it records itself, exactly as under a local worker; the worker records only
what the scheduler saw: the SLURM id, node and queue wait, and an end the job never recorded (killed
on the node, out of time or memory: the scheduler's state and reason). A node failure or preemption
submits the job once more, then fails it with the reason; a job the scheduler no longer knows is
failed as lost; cancel is scancel. If the worker dies, the reaper (`JobQueue.reap`) ends its jobs
and scancels them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from navlab.lab import launcher, sandbox
from navlab.lab.jobs import slurm
from navlab.lab.jobs.jailing import EventReader, JailPlan, jail_plan
from navlab.lab.jobs.queue import Job, JobQueue
from navlab.lab.replicates import train_seeds

log = logging.getLogger("navlab.slurm")
BACKEND = "slurm"
#: Polls in a row in which SLURM did not know a submitted job before it counts as lost.
LOST_AFTER_POLLS = 3
#: Where the batch scripts and the jail descriptions live: in the lab, outside every run directory
#: (a jailed job writes its run directory and must not edit what starts its next attempt).
SCRIPTS = "slurm"


@dataclass
class Tracked:
    job: Job
    task_id: str  # the SLURM job, or array task "12_0"
    plan: JailPlan | None
    events: EventReader | None
    unknown_polls: int = 0
    requeues: int = 0


class SlurmWorker:
    """Submits and follows the lab's jobs on SLURM. `SlurmWorker(lab).run()`; set `stopping` to stop."""

    def __init__(self, lab_root: str | Path, *, settings: slurm.SlurmSettings | None = None,
                 name: str | None = None, poll_s: float | None = None, heartbeat_s: float = 1.0,
                 max_in_flight: int = 64, retry_submit_s: float = 10.0, job_timeout_s: float | None = None):
        self.lab_root = Path(lab_root).resolve()
        self.queue = JobQueue(self.lab_root)
        self.name = name or f"slurm-worker-{os.getpid()}"
        self.heartbeat_s = heartbeat_s
        self.job_timeout_s = job_timeout_s
        self.stopping = threading.Event()
        self.settings = settings or slurm.load_settings(self.lab_root)
        self.scheduler = slurm.Scheduler(self.settings)
        self.poll_s = poll_s if poll_s is not None else self.settings.poll_s
        self.max_in_flight = max_in_flight
        self.retry_submit_s = retry_submit_s
        self.tracked: dict[str, Tracked] = {}
        self.scripts = self.lab_root / SCRIPTS
        self.scripts.mkdir(exist_ok=True)
        self._submit_blocked_until = 0.0

    # -- the loop -------------------------------------------------------------------------------------

    def run(self, *, max_jobs: int | None = None, idle_exit_s: float | None = None) -> int:
        """Submit and follow jobs until stopped (or `max_jobs` submitted and ended, or idle)."""
        submitted, idle_since, last_beat, last_poll = 0, time.monotonic(), 0.0, 0.0
        while not self.stopping.is_set():
            self.queue.reap()
            if max_jobs is None or submitted < max_jobs:
                submitted += self._claim_and_submit(None if max_jobs is None else max_jobs - submitted)
            now = time.monotonic()
            if now - last_beat >= self.heartbeat_s:
                last_beat = now
                self._beat()
            if now - last_poll >= self.poll_s:
                last_poll = now
                self._poll()
            for t in list(self.tracked.values()):
                if t.events is not None:
                    t.events.read()
            if self.tracked:
                idle_since = time.monotonic()
            elif max_jobs is not None and submitted >= max_jobs:
                break
            elif idle_exit_s is not None and time.monotonic() - idle_since > idle_exit_s:
                break
            self.stopping.wait(min(0.2, self.poll_s))
        self._stop_all()
        return submitted

    def _claim_and_submit(self, budget: int | None) -> int:
        if time.monotonic() < self._submit_blocked_until:
            return 0
        claimed: list[Job] = []
        while len(self.tracked) + len(claimed) < self.max_in_flight and (budget is None or len(claimed) < budget):
            job = self.queue.claim(self.name, os.getpid(), backend=BACKEND)
            if job is None:
                break
            claimed.append(job)
        groups: dict[tuple, list[Job]] = {}
        for job in claimed:  # a card's seeds of one kind, ready together: one array job
            groups.setdefault((job.card_id, job.kind), []).append(job)
        for jobs in groups.values():
            self._submit(jobs)
        return len(claimed)

    def _submit(self, jobs: list[Job], *, requeued: bool = False) -> None:
        ready: list[tuple[Job, JailPlan | None]] = []
        for job in jobs:
            plan = jail_plan(self.queue, self.lab_root, job, self.job_timeout_s, self.name)
            if isinstance(plan, str):
                self.queue.finish(job.id, "failed", error=plan)
                log.error("%s refused %s: %s", self.name, job.id, plan)
                continue
            ready.append((job, plan))
        if not ready:
            return
        commands, run_dirs = [], []
        for job, plan in ready:
            run_dir = self.queue.runs / job.id
            run_dirs.append(run_dir)
            commands.append(self._task_command(job, plan, run_dir))
            self.queue.hand_to_scheduler(job.id, BACKEND, requeued=requeued)
        first = ready[0][0]
        name = f"navlab-{first.kind}-{first.card_id or first.id}"[:64]
        limits = [plan.timeout_s for _, plan in ready if plan is not None and plan.timeout_s]
        script = slurm.batch_script(self.settings, name=name, kind=first.kind, scale=slurm.scale_of(first.spec),
                                    run_dirs=run_dirs, commands=commands, limit_s=max(limits) if limits else None,
                                    seeds=max(len(train_seeds(job.spec)) for job, _ in ready))
        try:
            slurm_id = self.scheduler.submit(script, self.scripts / f"{first.id}.sh")
        except slurm.SlurmError as exc:
            why = f"not submitted to SLURM ({exc}); it stays queued and is tried again"
            for job, _ in ready:
                self.queue.unclaim(job.id, why)
            log.error("%s: %s", self.name, why)
            self._submit_blocked_until = time.monotonic() + self.retry_submit_s
            return
        for i, (job, plan) in enumerate(ready):
            task_id = slurm_id if len(ready) == 1 else f"{slurm_id}_{i}"
            if not self.queue.record_scheduler_id(job.id, task_id):  # reaped while sbatch ran: not ours now
                self.scheduler.cancel(task_id)
                log.warning("%s: %s was taken back while it was submitted; SLURM job %s cancelled", self.name,
                            job.id, task_id)
                continue
            events = EventReader(self.queue, job, self.queue.runs / job.id) if plan is not None else None
            previous = self.tracked.get(job.id)
            self.tracked[job.id] = Tracked(job=job, task_id=task_id, plan=plan, events=events,
                                           requeues=(previous.requeues + 1) if previous and requeued else 0)
            log.info("%s submitted %s as SLURM job %s", self.name, job.id, task_id)

    def _task_command(self, job: Job, plan: JailPlan | None, run_dir: Path) -> list[str]:
        """The batch step of one job: `task_main` marks it started on the node, then runs it as a local
        worker would (the jailed command line, with its limits, written beside the scripts)."""
        argv = [self.settings.python, "-m", "navlab.lab.jobs.slurm_worker", "--task", str(self.lab_root), job.id]
        if plan is not None:
            jailed = sandbox.command([self.settings.python, "-m", "navlab.lab.jobs.runner", "--jailed", str(run_dir)],
                                     writable=run_dir, readable=plan.readable, hide=[self.lab_root])
            sandbox.give_to_jail(run_dir)
            jail_file = self.scripts / f"{job.id}.jail.json"
            jail_file.write_text(json.dumps({"argv": jailed, "limits": dataclasses.asdict(plan.limits),
                                             "timeout_s": plan.timeout_s}))
            argv += ["--jail", str(jail_file)]
        return argv

    # -- following -------------------------------------------------------------------------------------

    def _beat(self) -> None:
        states = self.queue.heartbeat_many(list(self.tracked), os.getpid())
        for job_id, (state, cancel) in states.items():
            t = self.tracked.get(job_id)
            if t is None:
                continue
            if state == "cancelled" or (cancel and state == "running"):
                self.scheduler.cancel(t.task_id)
                if state != "cancelled":
                    self.queue.finish(job_id, "cancelled", error=f"cancelled while running; SLURM job {t.task_id} "
                                                                 "scancelled")
                log.info("%s cancelled %s (SLURM job %s)", self.name, job_id, t.task_id)
                self._done(job_id)
            # A job that recorded its end itself is followed until SLURM says it ended too (its final state).

    def _poll(self) -> None:
        if not self.tracked:
            return
        bases = sorted({t.task_id.split("_")[0] for t in self.tracked.values()})
        states = self.scheduler.states(bases)
        if states is None:  # the controller did not answer: nothing is concluded from silence
            for job_id in self.tracked:
                self.queue.record_scheduler_state(job_id, "UNREACHABLE", None, None,
                                                  "SLURM's controller does not answer; waiting")
            return
        for job_id, t in list(self.tracked.items()):
            seen = states.get(t.task_id)
            if seen is None:
                t.unknown_polls += 1
                if t.unknown_polls >= LOST_AFTER_POLLS:
                    self._end(t, f"SLURM lost job {t.task_id}: neither squeue nor sacct knows it; relaunch")
                continue
            t.unknown_polls = 0
            self._follow(t, seen)

    def _follow(self, t: Tracked, seen: slurm.TaskState) -> None:
        mapped = slurm.navlab_state(seen.state)
        if mapped == "queued":
            self.queue.record_scheduler_state(t.job.id, seen.state, None, None,
                                              f"waiting in SLURM ({seen.reason or seen.state})")
            return
        started = slurm.slurm_time(seen.started) if seen.node else None
        self.queue.record_scheduler_state(t.job.id, seen.state, seen.node, started)
        if mapped == "running":
            return
        if t.events is not None:
            t.events.read()
            if t.events.finish is not None:
                t.events.record_finish()
        job = self.queue.get(t.job.id)
        if job.state in ("succeeded", "failed", "cancelled"):
            self._done(t.job.id)
            return
        state = seen.state.split()[0].rstrip("+")
        where = f" on node {seen.node}" if seen.node else ""
        if state in slurm.REQUEUE_ONCE:
            if t.requeues < 1:
                log.warning("%s: SLURM job %s ended %s%s; submitting %s once more", self.name, t.task_id, state,
                            where, t.job.id)
                self._submit([job], requeued=True)
                return
            self._end(t, f"SLURM job {t.task_id} ended {state}{where} ({seen.reason or 'no reason given'}) twice; "
                         "it was requeued once already — relaunch when the cluster is healthy")
            return
        code = self.scheduler.exit_code(t.task_id)
        why = {"TIMEOUT": "it ran past its time limit (navlab.toml [jobs.slurm] minutes)",
               "OUT_OF_MEMORY": "it ran out of memory (navlab.toml [jobs.slurm] mem)",
               "CANCELLED": "it was cancelled in SLURM, not through navlab"}.get(state, "")
        signal_no = code.split(":")[1] if code and ":" in code else "0"
        if signal_no not in ("", "0"):
            why = f"killed by signal {signal_no}" + (f"; {why}" if why else "")
        detail = ", ".join(x for x in (why, f"exit code {code}" if code else "",
                                       f"reason {seen.reason}" if seen.reason else "") if x)
        self._end(t, f"SLURM job {t.task_id} ended {state}{where} without the job recording a result"
                     f"{' (' + detail + ')' if detail else ''}; see the job log")

    def _end(self, t: Tracked, error: str) -> None:
        self.queue.end_scheduled(t.job.id, "failed", error[:2000])
        log.warning("%s: %s failed: %s", self.name, t.job.id, error)
        self._done(t.job.id)

    def _done(self, job_id: str) -> None:
        t = self.tracked.pop(job_id, None)
        if t is not None and t.plan is not None:  # as after a local jailed run: no links left for readers
            sandbox.seal(self.queue.runs / job_id)

    def _stop_all(self) -> None:
        """The worker stops: jobs still waiting in SLURM go back to the queue as they were; running ones are
        scancelled and failed for a relaunch, as a local worker's are."""
        for job_id, t in list(self.tracked.items()):
            job = self.queue.get(job_id)
            if job.state in ("queued", "running"):  # one that recorded its end is left to end in SLURM
                self.scheduler.cancel(t.task_id)
            if job.state == "queued":
                self.queue.unclaim(job_id, f"worker {self.name} stopped before SLURM started it; queued again")
            elif job.state == "running":
                self.queue.end_scheduled(job_id, "failed", f"worker {self.name} stopped before the job ended; "
                                                           f"SLURM job {t.task_id} scancelled; relaunch")
            self._done(job_id)


# -- the batch step ----------------------------------------------------------------------------------


def task_main(lab_root: Path, job_id: str, jail_file: Path | None) -> int:
    """On the node: mark the job running (or end at once if it was cancelled while it waited), then
    run it exactly as a local worker's child would."""
    from navlab.lab.jobs.queue import JobQueue

    if not JobQueue(lab_root).started_on_node(job_id, socket.gethostname()):
        print(f"navlab: job {job_id} is no longer waiting to run (cancelled?); not running it", file=sys.stderr)
        return 0
    if jail_file is None:
        from navlab.lab.jobs import runner

        return runner.main([str(lab_root), job_id])
    described = json.loads(jail_file.read_text())
    launcher.take_on(sandbox.rlimits(sandbox.Limits(**described["limits"])))
    sys.stdout.flush()
    os.execv(described["argv"][0], described["argv"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m navlab.lab.jobs.slurm_worker")
    p.add_argument("--task", nargs=2, metavar=("LAB", "JOB_ID"), required=True,
                   help="the batch step of one SLURM job (written by the SLURM worker)")
    p.add_argument("--jail", type=Path, help="the jailed command line and limits of a job that imports plugin code")
    args = p.parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    return task_main(Path(args.task[0]), args.task[1], args.jail)


if __name__ == "__main__":
    sys.exit(main())

"""SLURM, the second backend of the job queue: settings, the sbatch script, the scheduler's commands.

With ``backend = "slurm"`` each navlab job becomes one SLURM job (a card's staged seeds one array job)
whose batch script runs the very entry point a local worker starts — ``python -m
navlab.lab.jobs.runner LAB JOB_ID``, or the sandbox around it for plugin code — so records, hashes and
card writes are those of a local run. The lab folder must be on a file system the nodes share.
`navlab.lab.jobs.slurm_worker` claims jobs, submits them and follows them; this module only speaks to
the scheduler. Every command runs with a timeout; a command that cannot be run or answers nothing
useful raises `SlurmError` with what to do.

Settings come from the lab's ``navlab.toml`` (``[jobs]`` and ``[jobs.slurm]``, see the README).
"""

from __future__ import annotations

import math
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navlab.lab.jobs.errors import JobError
from navlab.lab.processes import PROJECT_ROOT

LAB_CONFIG = "navlab.toml"
BACKENDS = ("local", "slurm")
SCALES = ("paper", "small", "tiny")
#: Expert transitions of each scale's anchor (`navlab.lab.anchors.TRANSITIONS`): how a job's scale is read.
SCALE_TRANSITIONS = {"paper": 8_650_000, "small": 60_000, "tiny": 10_000}
#: Wall-clock limits in minutes by kind and scale (a paper-scale training is hours on a GPU).
DEFAULT_MINUTES = {
    "generate-data": {"paper": 240, "small": 60, "tiny": 15},
    "train": {"paper": 1440, "small": 120, "tiny": 20},
    "evaluate": {"paper": 240, "small": 60, "tiny": 15},
    "diagnose": {"paper": 120, "small": 30, "tiny": 15},
}
OTHER_MINUTES = {"paper": 240, "small": 60, "tiny": 15}

#: SLURM job states and what navlab makes of them.
PENDING = {"PENDING", "CONFIGURING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "RESV_DEL_HOLD", "SUSPENDED",
           "STOPPED", "RESIZING", "SIGNALING", "STAGE_OUT"}
RUNNING = {"RUNNING", "COMPLETING"}
#: Ended through no fault of the job: it is submitted once more, then failed with the reason.
REQUEUE_ONCE = {"NODE_FAIL", "PREEMPTED", "BOOT_FAIL"}
ENDED = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "OUT_OF_MEMORY", "DEADLINE", "REVOKED", "SPECIAL_EXIT",
         *REQUEUE_ONCE}


class SlurmError(JobError):
    """The scheduler refused a command, timed out, or is misconfigured; the message says what to do."""


def navlab_state(slurm_state: str) -> str:
    """navlab's job state for a SLURM state: queued (waiting in SLURM), running, or ended (its outcome
    is what the job recorded, else the scheduler's reason)."""
    state = slurm_state.split()[0].rstrip("+")  # "CANCELLED by 0" -> CANCELLED
    if state in PENDING:
        return "queued"
    if state in RUNNING:
        return "running"
    return "ended"


@dataclass
class Resources:
    cpus: int = 1
    gpus: int = 0
    mem: str | None = None


@dataclass
class SlurmSettings:
    """``[jobs.slurm]`` of the lab's navlab.toml; every key optional."""

    partition: str | None = None
    account: str | None = None
    qos: str | None = None
    cpus: int = 4
    gpus: int = 1
    mem: str | None = "16G"
    #: Per kind: {"cpus", "gpus", "mem"} overriding the above.
    kinds: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Per kind: minutes by scale, or one number for every scale.
    minutes: dict[str, Any] = field(default_factory=dict)
    #: Extra ``#SBATCH`` options, verbatim (e.g. "--constraint=h100").
    extra: list[str] = field(default_factory=list)
    poll_s: float = 5.0
    command_timeout_s: float = 30.0
    #: Shell lines run before the job (e.g. "module load cuda"); the job inherits the submitting environment.
    setup: list[str] = field(default_factory=list)
    python: str = sys.executable

    def resources(self, kind: str) -> Resources:
        over = self.kinds.get(kind, {})
        return Resources(cpus=int(over.get("cpus", self.cpus)), gpus=int(over.get("gpus", self.gpus)),
                         mem=over.get("mem", self.mem))

    def minutes_for(self, kind: str, scale: str) -> int:
        given = self.minutes.get(kind)
        if isinstance(given, (int, float)):
            return int(given)
        table = {**DEFAULT_MINUTES.get(kind, OTHER_MINUTES), **(given or {})}
        return int(table.get(scale, table["paper"]))


KNOWN_KEYS = set(SlurmSettings.__dataclass_fields__)


def read_lab_config(lab_root: Path) -> dict[str, Any]:
    path = Path(lab_root) / LAB_CONFIG
    if not path.is_file():
        return {}
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SlurmError(f"{path} is not valid TOML ({exc}); fix it or remove it (the local backend needs none)") \
            from None


def backend_of(lab_root: Path, override: str | None = None) -> str:
    """The lab's job backend: `override` (the command line), else navlab.toml's [jobs] backend, else local."""
    backend = override or read_lab_config(lab_root).get("jobs", {}).get("backend") or "local"
    if backend not in BACKENDS:
        raise SlurmError(f"unknown job backend {backend!r} (in --backend or {Path(lab_root) / LAB_CONFIG} [jobs] "
                         f"backend); use one of {', '.join(BACKENDS)}")
    return backend


def load_settings(lab_root: Path) -> SlurmSettings:
    raw = dict(read_lab_config(lab_root).get("jobs", {}).get("slurm", {}))
    unknown = sorted(set(raw) - KNOWN_KEYS)
    if unknown:
        raise SlurmError(f"{Path(lab_root) / LAB_CONFIG} [jobs.slurm] has unknown keys {', '.join(unknown)}; "
                         f"known keys: {', '.join(sorted(KNOWN_KEYS))}")
    return SlurmSettings(**raw)


def scale_of(spec: dict[str, Any]) -> str:
    """A job's scale, read from the expert transitions its dataset has (the anchors' sizes)."""
    config = spec.get("config") or {}
    transitions = spec.get("transitions") or (config.get("dataset") or {}).get("transitions")
    if not transitions:
        return "small"
    for scale in SCALES:
        if transitions >= SCALE_TRANSITIONS[scale]:
            return scale
    return "tiny"


def _minutes_text(minutes: int) -> str:
    return f"{minutes // 60}:{minutes % 60:02d}:00"


def batch_script(settings: SlurmSettings, *, name: str, kind: str, scale: str, run_dirs: list[Path],
                 commands: list[list[str]], limit_s: float | None = None, seeds: int = 1) -> str:
    """The sbatch script of one job, or of an array whose task i runs ``commands[i]`` in ``run_dirs[i]``
    (its log: that directory's log.txt, as a local run's). `limit_s`, a jailed job's wall clock, caps
    the time limit: SLURM enforces it as a local worker would. `seeds`: a train job of several seeds
    trains them as one program, which costs up to that many times one seed's time (on a CPU; about
    1.2–1.5× on a GPU), so the kind's minutes are multiplied by it."""
    res = settings.resources(kind)
    minutes = settings.minutes_for(kind, scale) * max(1, seeds)
    if limit_s:
        minutes = min(minutes, max(1, math.ceil(limit_s / 60)))
    lines = ["#!/bin/bash", f"#SBATCH --job-name={name}", f"#SBATCH --cpus-per-task={res.cpus}",
             f"#SBATCH --time={_minutes_text(minutes)}", "#SBATCH --no-requeue",
             "#SBATCH --nodes=1", "#SBATCH --ntasks=1"]
    if res.gpus:
        lines.append(f"#SBATCH --gpus={res.gpus}")
    if res.mem:
        lines.append(f"#SBATCH --mem={res.mem}")
    for key in ("partition", "account", "qos"):
        if getattr(settings, key):
            lines.append(f"#SBATCH --{key}={getattr(settings, key)}")
    lines += [f"#SBATCH {opt}" for opt in settings.extra]
    if len(commands) == 1:
        # Appended, as a local worker does: an earlier attempt's log stays above this one's.
        lines += [f"#SBATCH --output={run_dirs[0] / 'log.txt'}", "#SBATCH --open-mode=append",
                  f"#SBATCH --chdir={run_dirs[0]}"]
        pick = ""
    else:
        # One array task per job; each writes its own run directory's log (an array has one pattern).
        lines += [f"#SBATCH --array=0-{len(commands) - 1}", "#SBATCH --output=/dev/null"]
        dirs = " ".join(shlex.quote(str(d)) for d in run_dirs)
        pick = f"dirs=({dirs})\nrun_dir=${{dirs[$SLURM_ARRAY_TASK_ID]}}\ncd \"$run_dir\"\nexec >>\"$run_dir/log.txt\" 2>&1\n"
    body = ["", "set -e", f"export PYTHONPATH={shlex.quote(str(PROJECT_ROOT))}${{PYTHONPATH:+:$PYTHONPATH}}",
            *settings.setup]
    body.append(pick + 'echo "navlab: SLURM job ${SLURM_JOB_ID} on $(hostname) (task ${SLURM_ARRAY_TASK_ID:-0})"')
    if len(commands) == 1:
        body.append("exec " + shlex.join(commands[0]))
    else:
        body.append("case $SLURM_ARRAY_TASK_ID in")
        body += [f"  {i}) exec {shlex.join(cmd)} ;;" for i, cmd in enumerate(commands)]
        body.append("esac")
    return "\n".join(lines + body) + "\n"


@dataclass
class TaskState:
    """One SLURM job (or array task) as the scheduler reports it."""

    task_id: str  # "12" or "12_0"
    state: str
    reason: str | None = None
    node: str | None = None
    submitted: str | None = None
    started: str | None = None
    exit_code: str | None = None


class Scheduler:
    """The SLURM commands navlab runs, each with a timeout (run them off any event loop)."""

    def __init__(self, settings: SlurmSettings):
        self.settings = settings

    def _run(self, argv: list[str], *, check: bool = True, stdin: str | None = None) -> subprocess.CompletedProcess:
        if shutil.which(argv[0]) is None:
            raise SlurmError(f"{argv[0]} is not on PATH: the slurm backend needs the SLURM client commands "
                             f"(sbatch, squeue, scancel) on this machine, or run with --backend local")
        try:
            done = subprocess.run(argv, capture_output=True, text=True, timeout=self.settings.command_timeout_s,
                                  input=stdin, stdin=None if stdin is not None else subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise SlurmError(f"{shlex.join(argv)} did not answer within {self.settings.command_timeout_s:g} s; "
                             "is slurmctld up? (scontrol ping)") from None
        if check and done.returncode != 0:
            raise SlurmError(f"{argv[0]} refused: {done.stderr.strip() or done.stdout.strip() or 'no message'}")
        return done

    def check(self) -> None:
        """At start-up: the commands exist, the controller answers, the partition exists and the
        account is accepted (sbatch --test-only submits nothing)."""
        for tool in ("sbatch", "squeue", "scancel"):
            if shutil.which(tool) is None:
                raise SlurmError(f"{tool} is not on PATH: the slurm backend needs the SLURM client commands on this "
                                 "machine (or run with --backend local)")
        s = self.settings
        if s.partition:
            known = self._run(["sinfo", "-h", "-o", "%R"]).stdout.split()
            if s.partition not in known:
                raise SlurmError(f"unknown SLURM partition {s.partition!r} (navlab.toml [jobs.slurm] partition); "
                                 f"this cluster has: {', '.join(known) or 'none'}")
        argv = ["sbatch", "--test-only", "--wrap", "true", "--time=1", "-o", "/dev/null"]
        argv += [f"--{k}={getattr(s, k)}" for k in ("partition", "account", "qos") if getattr(s, k)]
        done = self._run(argv, check=False)
        if done.returncode != 0:
            raise SlurmError(f"SLURM refuses navlab's jobs: {done.stderr.strip()} — check partition, account and qos "
                             "in navlab.toml [jobs.slurm]")

    def submit(self, script: str, script_path: Path) -> str:
        """Write and submit a batch script; the SLURM job id."""
        script_path.write_text(script)
        done = self._run(["sbatch", "--parsable", str(script_path)])
        job_id = done.stdout.strip().split(";")[0]
        if not job_id.isdigit():
            raise SlurmError(f"sbatch answered {done.stdout.strip()!r}, not a job id")
        return job_id

    def states(self, job_ids: list[str]) -> dict[str, TaskState] | None:
        """The state of each task of these SLURM jobs, keyed "12" / "12_0"; None when the controller does
        not answer (try again later). A job neither squeue nor sacct knows is absent: lost."""
        found: dict[str, TaskState] = {}
        for job_id in job_ids:
            try:
                done = self._run(["squeue", "-h", "-r", "--states=all", "-j", job_id, "-o", "%i|%T|%r|%N|%V|%S"],
                                 check=False)
            except SlurmError:
                return None
            if done.returncode == 0 and done.stdout.strip():
                for line in done.stdout.splitlines():
                    parts = (line.split("|") + [""] * 6)[:6]
                    found[parts[0]] = TaskState(parts[0], parts[1], _nz(parts[2]), _nz(parts[3]), _nz(parts[4]),
                                                _nz(parts[5]))
                continue
            if done.returncode != 0 and "Invalid job id" not in done.stderr:
                return None  # the controller is down or busy; not a verdict on the job
            found.update(self._accounted(job_id))
        return found

    def _accounted(self, job_id: str) -> dict[str, TaskState]:
        """A job the controller forgot (past MinJobAge), from the accounting database if there is one."""
        try:
            done = self._run(["sacct", "-n", "-P", "-X", "-j", job_id, "-o",
                              "JobID,State,Reason,NodeList,Submit,Start,ExitCode"], check=False)
        except SlurmError:
            return {}
        rows = {}
        for line in done.stdout.splitlines() if done.returncode == 0 else []:
            p = (line.split("|") + [""] * 7)[:7]
            rows[p[0]] = TaskState(p[0], p[1], _nz(p[2]), _nz(p[3]), _nz(p[4]), _nz(p[5]), _nz(p[6]))
        return rows

    def exit_code(self, task_id: str) -> str | None:
        """"code:signal" of an ended job or task (scontrol, else sacct)."""
        try:
            done = self._run(["scontrol", "show", "job", "-o", task_id], check=False)
        except SlurmError:
            return None
        for token in done.stdout.split():
            if token.startswith("ExitCode="):
                return token.split("=", 1)[1]
        rows = self._accounted(task_id)
        return rows[task_id].exit_code if task_id in rows else None

    def cancel(self, task_id: str, signal: str | None = None) -> None:
        self._run(["scancel", *([f"--signal={signal}"] if signal else []), task_id], check=False)


def _nz(value: str) -> str | None:
    value = value.strip()
    return None if value in ("", "N/A", "None", "Unknown", "(null)") else value


def cancel_quietly(task_id: str) -> None:
    """scancel without settings or complaint: the reaper ending the SLURM job of a worker that died."""
    if shutil.which("scancel") is None:
        return
    try:
        subprocess.run(["scancel", task_id], capture_output=True, timeout=30, stdin=subprocess.DEVNULL)
    except (subprocess.TimeoutExpired, OSError):
        pass


def slurm_time(text: str | None) -> float | None:
    """Seconds since the epoch of a SLURM timestamp (local time, "2026-12-15T12:49:25")."""
    if not text:
        return None
    try:
        return time.mktime(time.strptime(text, "%Y-%m-%dT%H:%M:%S"))
    except ValueError:
        return None


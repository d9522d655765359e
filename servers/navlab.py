"""navlab: workspaces, the envelope, the review gate, jobs, diagnostics and plots as MCP tools.

Training and evaluation never run inside a tool call: a tool submits jobs and returns their ids;
worker processes (``nodrift worker``, or ``--workers N`` embedded in this server) run them, on this
machine or, with ``--backend slurm``, as SLURM jobs. JAX is
imported only by the job processes: the envelope hash is computed from file bytes
(`navlab.sim.sweep`), and plots draw recorded arrays with matplotlib.
"""

from __future__ import annotations

import atexit
import logging
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import anyio
import mcp_types as types
from mcp.server.mcpserver import Image
from mcp.server.mcpserver.exceptions import ToolError
from pydantic import BaseModel, Field

from cards.errors import CardsError
from cards.lab_store import open_lab_store
from navlab.lab import components, launcher
from navlab.lab import plugin_api
from navlab.lab import diagnostics  # noqa: F401  (registers the built-in diagnostics; imports no JAX)
from navlab.lab.anchors import STREAMS, anchor_config
from navlab.lab.envelope import EnvelopeReport
from navlab.sim.errors import NavlabError
from navlab.lab.jobs import Job, slurm
from navlab.lab.jobs.queue import Artefact, Progress, start_reaper
from navlab.lab.processes import child_env, stop_all
from navlab.lab.service import Launched, NavLab
from navlab.lab.review import ApprovalStatus, Review
from navlab.lab.toolkit import ToolkitEntry
from navlab.lab.workspace import DiffEntry, ExperimentConfig, FileInfo, WorkspaceInfo
from servers.app import NodriftServer, ServerConfig
from servers.blocking import off_loop, off_loop_slow
from servers.enforce import current_caller
from servers.protocol import Change, in_thread, progress

DB = "navlab.db"
log = logging.getLogger("nodrift.navlab")
DASHBOARD = "navlab://dashboard"
JOB_URI = "navlab://jobs/{job_id}"
FINISHED = ("succeeded", "failed", "cancelled")

CardId = Annotated[str, Field(min_length=1, max_length=64, description="the card (and workspace) id")]
POLL_S = 1.0  # how often job changes are looked for (subscriptions, log lines, nav_job_status wait_s)
JobId = Annotated[str, Field(min_length=1, max_length=64, description="a job id from nav_launch or nav_queue")]
RelPath = Annotated[str, Field(min_length=1, max_length=500, description="path inside the workspace")]


#: What a plot tool returns: the numbers in words (for a reader who gets no image), then the PNG.
Figure = list[types.TextContent | Image]


def figure(text: str, path: Path) -> Figure:
    return [types.TextContent(type="text", text=text), Image(path=path)]


class QueuePage(BaseModel):
    jobs: list[Job]
    total: int
    next_cursor: str | None = Field(description="pass as cursor= for the next page; null when done")


class JobLog(BaseModel):
    job_id: str
    state: str
    lines: str


class DiagnosticResult(BaseModel):
    job_id: str
    state: str
    diagnostic: str
    card_id: str | None
    seed: int | None
    train_job: str | None
    progress: Progress
    result: dict[str, Any] | None = Field(description="the diagnostic's record (diagnostic.json) once succeeded")
    error: str | None
    artefacts: list[Artefact]


class AnchorInfo(BaseModel):
    stream: str
    scale: str
    config: ExperimentConfig


def start_workers(lab_root, count: int, devices: list[str], backend: str = "local") -> list[subprocess.Popen]:
    """Embedded workers: child processes that die with the server; with GPUs, one device each. With the
    slurm backend one worker submits every job to the cluster, whatever `count` says."""
    procs = []
    for i in range(1 if backend == "slurm" else count):
        device = ["--device", devices[i % len(devices)]] if devices and backend == "local" else []
        procs.append(launcher.popen([sys.executable, "-m", "navlab.lab.jobs.worker", str(lab_root), *device,
                                     "--backend", backend],
                                    cwd=lab_root, env=child_env(), stdin=subprocess.DEVNULL, stdout=sys.stderr,
                                    stderr=sys.stderr))

    atexit.register(stop_all, procs)
    return procs


def build(config: ServerConfig) -> NodriftServer:
    server = NodriftServer("navlab", config, db=DB, agent_errors=(NavlabError, CardsError),
                           instructions="Build, train and evaluate navigation policies; jobs run in workers.")
    lab = NavLab(server.lab.root, open_lab_store(server.lab.root))
    for card_id, outcome in lab.complete_launches().items():  # launches a killed server left half done
        log.warning("navlab start-up: the launch of %s was cut short; %s", card_id, outcome)
    start_reaper(server.lab.root)  # a dead worker's jobs fail within seconds, whatever is called
    backend = slurm.backend_of(server.lab.root, config.options.get("backend"))
    if backend == "slurm":  # a misconfigured cluster is said now, not at the first launch; nothing is claimed
        slurm.Scheduler(slurm.load_settings(server.lab.root)).check()
    workers = int(config.options.get("workers", 0) or 0)
    if workers > 0 or config.options.get("backend") == "slurm":
        devices = [d for d in config.options.get("devices", "").split(",") if d]
        start_workers(server.lab.root, max(1, workers), devices, backend)

    # -- workspaces ------------------------------------------------------------------------------

    @server.tool(title="Create a card's workspace")
    async def nav_workspace_create(card_id: CardId, parent: Annotated[str, Field(
            description="a card id whose workspace to copy, or 'anchor:<stream>' / 'anchor:<stream>@small'")]
                                   ) -> WorkspaceInfo:
        """Create the card's isolated workspace as a copy of its parent (a card's workspace or a stream anchor)."""
        return await off_loop(lab.create_workspace, card_id, parent)

    @server.tool(read_only=True, title="Read a workspace")
    async def nav_workspace_get(card_id: CardId) -> WorkspaceInfo:
        """Read a workspace: configuration, parent, content hash and files."""
        return await off_loop(lab.workspaces.info, card_id)

    @server.tool(destructive=True, idempotent=True, title="Edit the workspace configuration")
    async def nav_config_set(card_id: CardId, changes: Annotated[dict[str, Any], Field(
            description="dotted keys to values, e.g. {'trainer.learning_rate': 0.0003}; null removes a key")]
                             ) -> ExperimentConfig:
        """Edit the workspace's configuration (validated; an invalid change writes nothing)."""
        return await off_loop(lab.set_config, card_id, changes)

    @server.tool(read_only=True, title="Config diff against the parent")
    async def nav_workspace_diff(card_id: CardId) -> list[DiffEntry]:
        """The configuration keys that differ from the parent's: the card's config diff (part 3)."""
        return await off_loop(lab.workspaces.diff, card_id)

    @server.tool(read_only=True, title="List workspace files")
    async def nav_file_list(card_id: CardId) -> list[FileInfo]:
        """List the workspace's files: config.toml and plugins/ (the approved content), probes/ (diagnose only)."""
        return await off_loop(lab.workspaces.files, card_id)

    @server.tool(read_only=True, title="Read a workspace file")
    async def nav_file_read(card_id: CardId, path: RelPath) -> str:
        """Read a text file of the workspace (paths are confined to it)."""
        return await off_loop(lab.workspaces.read_file, card_id, path)

    @server.tool(destructive=True, idempotent=True, title="Write a workspace file")
    async def nav_file_write(card_id: CardId, path: RelPath, text: Annotated[str, Field(
            description="the file's whole new content (replaces what is there)")]) -> FileInfo:
        """Write a text file in the workspace (1 MB limit). plugins/*.py (and any file under plugins/) is code
        that train and evaluate jobs run: writing one voids the approval, and launching or relaunching needs a
        fresh review. probes/*.py is for diagnosis only: diagnose jobs load it after the plugins, it is outside
        the approved content, and writing one voids no approval and blocks no launch or relaunch — put a
        diagnostic written to analyse a launched card there (register it like a plugin's)."""
        return await off_loop(lab.workspaces.write_file, card_id, path, text)

    @server.tool(read_only=True, title="List components")
    async def nav_components(kind: Annotated[str | None, Field(
            description="encoder, action_head, reward_term, filter or diagnostic; omit for all")] = None
                             ) -> list[components.ComponentInfo]:
        """List registered components (built-in and plugin) with their parameters."""
        return components.listing(kind)

    @server.tool(read_only=True, title="Stream anchors")
    async def nav_anchors(scale: Annotated[Literal["paper", "small", "tiny"], Field(
            description="'paper' (the paper's budgets), 'small' or 'tiny' (quick runs)")] = "paper") -> list[AnchorInfo]:
        """Every paradigm stream (PIL control, PIL trajectory, IQL, PPO, privileged PPO, DAgger) and its anchor
        configuration at the scale asked."""
        return [AnchorInfo(stream=s, scale=scale, config=anchor_config(s, scale)) for s in STREAMS]

    # -- envelope and review ---------------------------------------------------------------------

    @server.tool(read_only=True, title="Check the fair-comparison envelope")
    async def nav_envelope_check(card_id: CardId) -> EnvelopeReport:
        """Check every pinned item of the fair-comparison envelope for this workspace: pass/fail and why."""
        return await in_thread(lab.envelope, card_id)  # in off_loop_slow's pool, reporting each step

    @server.tool(title="Review a workspace")
    async def nav_review(card_id: CardId, decision: Annotated[Literal["approve", "reject"], Field(
            description="'approve' or 'reject'")],
                         notes: Annotated[str, Field(min_length=1, description="what you checked and why")]) -> Review:
        """Approve or reject the workspace; an approval binds to its exact content (config.toml and every file under
        plugins/; probes/ are outside it) and needs a passing envelope."""
        caller = current_caller()
        return await off_loop_slow(lab.review, card_id, decision, notes, caller.role if caller else "unknown")

    @server.tool(read_only=True, title="Approval status")
    async def nav_approval(card_id: CardId) -> ApprovalStatus:
        """Is the workspace approved, and is the approval still valid for its current content? When void, the
        reason names the config keys and plugin files that changed."""
        return await off_loop(lab.approval, card_id)

    # -- jobs ------------------------------------------------------------------------------------

    @server.tool(destructive=True, title="Launch a card (freezes it)")
    async def nav_launch(card_id: CardId) -> Launched:
        """Launch an approved card: freezes its planning (irreversible: parts 2-4 can then only be amended),
        then data -> train seed 1 -> evaluate seed 1 (jobs)."""
        await progress(0, 2, "checking the approval and the envelope")
        launched = await off_loop_slow(lab.launch, card_id)
        await progress(2, 2, f"launched: {len(launched.jobs)} jobs queued")
        return launched

    @server.tool(title="Launch the remaining seeds")
    async def nav_launch_replicates(card_id: CardId, override: Annotated[bool, Field(
            description="operator only: launch even though seed 1 cratered")] = False) -> Launched:
        """Launch the remaining seeds once seed 1 is evaluated and did not crater."""
        caller = current_caller()
        if override and (caller is None or caller.role != "operator"):
            raise ToolError("only the operator may override a crater refusal; launch without override")
        return await off_loop_slow(lab.launch_replicates, card_id, override=override)

    @server.tool(title="Relaunch a failed job")
    async def nav_relaunch(job_id: JobId) -> Job:
        """Relaunch a failed or cancelled job; refused unless a debug note was appended to its card since it ended,
        and, when the configuration or plugins/ changed since the job's launch, until the code-reviewer approved
        the current content (probes/ do not count)."""
        return await off_loop(lab.relaunch, job_id)

    @server.tool(read_only=True, title="The job queue")
    async def nav_queue(state: Annotated[str | None, Field(description="queued, running, succeeded, failed, "
                                                                       "cancelled")] = None,
                        card_id: CardId | None = None,
                        limit: Annotated[int, Field(ge=1, le=200, description="jobs per page")] = 20,
                        cursor: Annotated[str | None, Field(description="next_cursor of the previous page")] = None
                        ) -> QueuePage:
        """List jobs, newest first, a page at a time."""
        offset = int(cursor) if cursor and cursor.isdigit() else 0
        jobs, total = await off_loop(lab.queue.list, state=state, card_id=card_id, limit=limit, offset=offset)
        nxt = str(offset + limit) if offset + limit < total else None
        return QueuePage(jobs=jobs, total=total, next_cursor=nxt)

    @server.tool(read_only=True, title="A job's status")
    async def nav_job_status(job_id: JobId, wait_s: Annotated[int, Field(ge=0, le=600, description=(
            "wait up to this many seconds for the job to finish (succeeded, failed or cancelled), sending "
            "progress notifications meanwhile when the client asked for them; 0 answers at once"))] = 0) -> Job:
        """One job: state, attempts, progress (fraction, message, rate, ETA), result, error, artefacts, and where
        it runs: the backend, and on SLURM its job id, state there, node and queue wait."""
        job = await off_loop(lab.queue.get, job_id)  # a read reaps a dead worker's job first
        deadline = anyio.current_time() + wait_s
        while job.state not in FINISHED and anyio.current_time() < deadline:
            await progress(job.progress.fraction or 0.0, 1.0, f"{job.state}: {job.progress.message or job.kind}")
            await anyio.sleep(min(POLL_S, max(0.0, deadline - anyio.current_time())))
            job = await off_loop(lab.queue.get, job_id)
        if wait_s:
            await progress(1.0 if job.state == "succeeded" else job.progress.fraction or 0.0, 1.0, job.state)
        return job

    @server.tool(read_only=True, title="A job's log")
    async def nav_job_log(job_id: JobId, lines: Annotated[int, Field(
            ge=1, le=2000, description="how many of the last lines")] = 50) -> JobLog:
        """The last lines of a job's log."""
        job = await off_loop(lab.queue.get, job_id)
        return JobLog(job_id=job_id, state=job.state, lines=await off_loop(lab.queue.tail, job_id, lines))

    @server.tool(destructive=True, idempotent=True, title="Cancel a job")
    async def nav_job_cancel(job_id: JobId) -> Job:
        """Cancel a queued job, or end a running job's process group."""
        return await off_loop(lab.queue.cancel, job_id)

    # -- plots -----------------------------------------------------------------------------------

    @server.tool(read_only=True, title="Plot density-success profiles")
    async def nav_plot_profile(card_ids: Annotated[list[str], Field(
            min_length=1, max_length=8, description="cards of one stream, drawn against its anchor")]) -> Figure:
        """PNG: the density-success profile of one or more cards against their stream's anchor (and the numbers
        as text)."""
        from navlab.sim.plots import density_profile_png, density_profile_text

        cards = await off_loop(lambda: [lab.cards.get(c) for c in card_ids])
        anchor = (await off_loop(lab.cards.get_stream, cards[0].header.stream)).anchor
        path = await off_loop_slow(density_profile_png, cards, anchor, server.lab.root / "runs" / "plots")
        return figure(density_profile_text(cards, anchor), path)

    def diagnose_job(job_id: str, *, succeeded: bool = False) -> Job:
        job = lab.queue.get(job_id)
        if job.kind != "diagnose":
            raise ToolError(f"job {job_id!r} is a {job.kind} job; give the id of a diagnose job (from nav_diagnose)")
        if succeeded and job.state != "succeeded":
            raise ToolError(f"diagnose job {job_id!r} is {job.state}"
                            + (f" ({job.error})" if job.error else "; wait for it (nav_diagnostic_result)"))
        return job

    def plots_dir(job_id: str):
        out = lab.queue.runs / job_id / "plots"
        out.mkdir(parents=True, exist_ok=True)
        return out

    @server.tool(read_only=True, title="Plot a recorded episode")
    async def nav_plot_episode(job_id: JobId, episode: Annotated[int, Field(
            ge=0, le=7, description="which recorded episode of the rollout job (0 = the first index)")] = 0,
                               step: Annotated[int | None, Field(ge=0, description="the step whose LiDAR is "
                                                                 "drawn; omit for the last")] = None) -> Figure:
        """PNG: top-down view of one episode a `rollout` diagnose job recorded (trees, path, LiDAR at a step), and
        the episode in words."""
        import numpy as np

        from navlab.sim.plots import rollout_episode_png, rollout_episode_text

        job = await off_loop(diagnose_job, job_id, succeeded=True)
        path = lab.queue.runs / job_id / "rollout.npz"
        if not path.is_file():
            raise ToolError(f"diagnose job {job_id!r} ran {job.spec.get('diagnostic')!r}, which recorded no "
                            "rollout; run nav_diagnose with diagnostic 'rollout' first")
        data = dict(np.load(path))
        if episode >= len(data["steps"]):
            raise ToolError(f"job {job_id!r} recorded {len(data['steps'])} episodes; episode is 0 to "
                            f"{len(data['steps']) - 1}")
        name = f"episode-{episode}-step-{'last' if step is None else step}.png"
        return figure(rollout_episode_text(data, episode, step),
                      await off_loop_slow(rollout_episode_png, data, episode, plots_dir(job_id) / name, step))

    @server.tool(read_only=True, title="Plot action histograms")
    async def nav_plot_actions(job_id: JobId) -> Figure:
        """PNG: the vx / vy / vyaw histograms of an `action-distribution` diagnose job, and their summary as text."""
        from navlab.sim.plots import action_histograms_png, action_histograms_text

        job = await off_loop(diagnose_job, job_id, succeeded=True)
        result = (job.result or {}).get("result") or {}
        if "axes" not in result:
            raise ToolError(f"diagnose job {job_id!r} ran {job.spec.get('diagnostic')!r}, which has no action "
                            "histograms; run nav_diagnose with diagnostic 'action-distribution'")
        return figure(action_histograms_text(result),
                      await off_loop_slow(action_histograms_png, result, plots_dir(job_id) / "actions.png"))

    @server.tool(read_only=True, title="A diagnose job's figure")
    async def nav_diagnostic_image(job_id: JobId, name: Annotated[str, Field(
            min_length=1, max_length=200, description="file name of a PNG the job wrote, e.g. failure-modes.png")]
                                   ) -> Figure:
        """PNG: one figure a diagnose job wrote (its artefacts list them), e.g. a plugin diagnostic's plot."""
        job = await off_loop(diagnose_job, job_id, succeeded=True)
        run_dir = (lab.queue.runs / job_id).resolve()
        pngs = {Path(a.path).name: a.path for a in job.artefacts
                if a.path.endswith(".png") and Path(a.path).resolve().is_relative_to(run_dir)}
        if name not in pngs:
            raise ToolError(f"diagnose job {job_id!r} wrote no {name!r}; its PNGs: {', '.join(sorted(pngs)) or 'none'}")
        return figure(f"{name}: a figure of diagnose job {job_id} ({job.spec.get('diagnostic')}); its numbers "
                      "are in nav_diagnostic_result", Path(pngs[name]))

    # -- diagnostics and the shared toolkit -------------------------------------------------------

    @server.tool(title="Run a diagnostic")
    async def nav_diagnose(card_id: CardId, seed: Annotated[int, Field(ge=0, description="the trained seed")],
                           diagnostic: Annotated[str, Field(min_length=1, max_length=64, description=(
                               "failure-modes, action-distribution, lidar-sensitivity, rollout, a promoted toolkit "
                               "diagnostic, or one the card's plugins register"))],
                           params: Annotated[dict[str, Any] | None, Field(description=(
                               "the diagnostic's parameters (nav_components kind=diagnostic lists the built-ins'), "
                               "e.g. {'episodes': 10}; diagnostics run on the search sweep (the pinned forests) "
                               "only: 'sweep' may be 'search', never 'report'"))] = None,
                           train_job: Annotated[str | None, Field(description=(
                               "a train job id; omit for the card's newest train job of this seed"))] = None) -> Job:
        """Queue a diagnostic of a trained seed (runs in a worker; it loads the card's plugins/ and probes/);
        poll it with nav_diagnostic_result."""
        return await off_loop(lab.diagnose, card_id, seed, diagnostic, params or {}, train_job)

    @server.tool(read_only=True, title="A diagnostic's result")
    async def nav_diagnostic_result(job_id: JobId) -> DiagnosticResult:
        """A diagnose job's state and, once it succeeded, its result and files (JSON, PNGs, rollout.npz)."""
        job = await off_loop(diagnose_job, job_id)  # a read reaps a dead worker's job first
        return DiagnosticResult(job_id=job.id, state=job.state, diagnostic=job.spec.get("diagnostic", ""),
                                card_id=job.card_id, seed=job.spec.get("seed"), train_job=job.spec.get("train_job"),
                                progress=job.progress, result=job.result, error=job.error, artefacts=job.artefacts)

    @server.tool(read_only=True, title="The shared toolkit")
    async def nav_toolkit_list(state: Annotated[Literal["pending", "promoted"] | None, Field(
            description="'pending' or 'promoted'; omit for both")] = None) -> list[ToolkitEntry]:
        """The shared toolkit: diagnostics proposed from workspaces; promoted ones run for every card."""
        return await off_loop(lab.toolkit.list, state)

    @server.tool(title="Propose a toolkit diagnostic")
    async def nav_toolkit_propose(card_id: CardId, name: Annotated[str, Field(
            min_length=1, max_length=48, description="the diagnostic's registered name")],
                                  description: Annotated[str, Field(min_length=1, max_length=2000, description=(
                                      "what it measures and how to read its result"))]) -> ToolkitEntry:
        """Propose a diagnostic that the card's workspace plugins register for the shared toolkit (pending)."""
        caller = current_caller()
        return await off_loop_slow(lab.toolkit.propose, card_id, lab.workspaces.path(card_id), name, description,
                                   caller.role if caller else "unknown")

    @server.tool(title="Promote a toolkit diagnostic (operator)")
    async def nav_toolkit_promote(name: Annotated[str, Field(
            min_length=1, max_length=48, description="a pending entry's name (nav_toolkit_list)")]) -> ToolkitEntry:
        """Operator: promote a pending toolkit diagnostic so every analysing role can run it."""
        caller = current_caller()
        if caller is None or caller.role != "operator":
            raise ToolError("only the operator may promote a toolkit diagnostic")
        return await off_loop(lab.toolkit.promote, name, caller.role)

    # -- resources -------------------------------------------------------------------------------

    @server.mcp.resource(JOB_URI, mime_type="application/json")
    async def job_resource(job_id: str) -> str:
        """One job as JSON (what nav_job_status returns); subscribe to hear when its state or progress changes."""
        return (await off_loop(lab.queue.get, job_id)).model_dump_json(indent=2)

    @server.mcp.resource(DASHBOARD, mime_type="text/markdown")
    async def dashboard() -> str:
        """The queue, running jobs with progress, and the latest result per stream."""
        return await off_loop(lab.dashboard)

    @server.mcp.resource("navlab://plugin-api", mime_type="text/markdown")
    def plugin_api_document() -> str:
        """How to write plugins (encoders, reward terms, ...): signatures, shapes, what is pinned, examples."""
        return plugin_api.document()

    # -- what subscribers and log listeners hear (servers.protocol) -------------------------------

    server.protocol.watch(JobWatcher(lab.queue.fingerprints), interval_s=POLL_S)
    server.protocol.completes("job_id", lambda prefix, _filled: lab.queue.fingerprints(), templates=[JOB_URI])
    server.protocol.completes("stream", lambda prefix, _filled: [*STREAMS, *(s.name for s in lab.cards.list_streams())])

    return server


class JobWatcher:
    """Compares the queue's job fingerprints with the last poll's: each job that changed updates its
    resource and the dashboard; a state change is also a log line. The first poll only takes note."""

    def __init__(self, fingerprints):
        self.fingerprints = fingerprints
        self.seen: dict[str, tuple] | None = None

    def __call__(self) -> list[Change]:
        now = self.fingerprints()
        before, self.seen = self.seen, now
        if before is None:
            return []
        changes = []
        for job_id, (kind, card, state, _fraction, _message) in now.items():
            old = before.get(job_id)
            if old == now[job_id]:
                continue
            uri = JOB_URI.format(job_id=job_id)
            if old is None or old[2] != state:
                was = "submitted" if old is None else old[2]
                changes.append(Change([uri], f"job {job_id} ({kind}{', card ' + card if card else ''}): {was} -> {state}",
                                      level="warning" if state == "failed" else "info"))
            else:
                changes.append(Change([uri]))
        if changes:
            changes.append(Change([DASHBOARD]))
        return changes

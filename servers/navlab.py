"""navlab: workspaces, the envelope, the review gate, jobs, diagnostics and plots as MCP tools.

Training and evaluation never run inside a tool call: a tool submits jobs and returns their ids;
worker processes (``nodrift worker``, or ``--workers N`` embedded in this server) run them. JAX is
imported only by the job processes and by the few tools that compute (envelope hash, plots).
"""

from __future__ import annotations

import atexit
import subprocess
import sys
from typing import Annotated, Any, Literal

from mcp.server.mcpserver import Image
from mcp.server.mcpserver.exceptions import ToolError
from pydantic import BaseModel, Field

from cards.errors import CardsError
from cards.lab import open_lab_store
from navlab import components
from navlab.anchors import STREAMS, anchor_config
from navlab.envelope import EnvelopeReport
from navlab.errors import NavlabError
from navlab.jobs import Job
from navlab.jobs.worker import PROJECT_ROOT
from navlab.lab import Launched, NavLab
from navlab.review import ApprovalStatus, Review
from navlab.workspace import DiffEntry, ExperimentConfig, FileInfo, WorkspaceInfo
from servers.app import NodriftServer, ServerConfig
from servers.enforce import current_caller

DB = "navlab.db"

CardId = Annotated[str, Field(min_length=1, max_length=64, description="the card (and workspace) id")]
JobId = Annotated[str, Field(min_length=1, max_length=64, description="a job id from nav_launch or nav_queue")]
RelPath = Annotated[str, Field(min_length=1, max_length=500, description="path inside the workspace")]


class QueuePage(BaseModel):
    jobs: list[Job]
    total: int
    next_cursor: str | None = Field(description="pass as cursor= for the next page; null when done")


class JobLog(BaseModel):
    job_id: str
    state: str
    lines: str


class AnchorInfo(BaseModel):
    stream: str
    scale: str
    config: ExperimentConfig


def start_workers(lab_root, count: int) -> list[subprocess.Popen]:
    """Embedded workers: child processes that die with the server."""
    procs = [subprocess.Popen([sys.executable, "-m", "navlab.jobs.worker", str(lab_root)], cwd=PROJECT_ROOT,
                              stdin=subprocess.DEVNULL, stdout=sys.stderr, stderr=sys.stderr)
             for _ in range(count)]

    def stop() -> None:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()

    atexit.register(stop)
    return procs


def build(config: ServerConfig) -> NodriftServer:
    server = NodriftServer("navlab", config, db=DB, agent_errors=(NavlabError, CardsError),
                           instructions="Build, train and evaluate navigation policies; jobs run in workers.")
    lab = NavLab(server.lab.root, open_lab_store(server.lab.root))
    if int(config.options.get("workers", 0) or 0) > 0:
        start_workers(server.lab.root, int(config.options["workers"]))

    # -- workspaces ------------------------------------------------------------------------------

    @server.tool()
    async def nav_workspace_create(card_id: CardId, parent: Annotated[str, Field(
            description="a card id whose workspace to copy, or 'anchor:<stream>' / 'anchor:<stream>@small'")]
                                   ) -> WorkspaceInfo:
        """Create the card's isolated workspace as a copy of its parent (a card's workspace or a stream anchor)."""
        return lab.create_workspace(card_id, parent)

    @server.tool(read_only=True)
    async def nav_workspace_get(card_id: CardId) -> WorkspaceInfo:
        """Read a workspace: configuration, parent, content hash and files."""
        return lab.workspaces.info(card_id)

    @server.tool()
    async def nav_config_set(card_id: CardId, changes: Annotated[dict[str, Any], Field(
            description="dotted keys to values, e.g. {'trainer.learning_rate': 0.0003}; null removes a key")]
                             ) -> ExperimentConfig:
        """Edit the workspace's configuration (validated; an invalid change writes nothing)."""
        return lab.set_config(card_id, changes)

    @server.tool(read_only=True)
    async def nav_workspace_diff(card_id: CardId) -> list[DiffEntry]:
        """The configuration keys that differ from the parent's: the card's config diff (part 3)."""
        return lab.workspaces.diff(card_id)

    @server.tool(read_only=True)
    async def nav_file_list(card_id: CardId) -> list[FileInfo]:
        """List the workspace's files."""
        return lab.workspaces.files(card_id)

    @server.tool(read_only=True)
    async def nav_file_read(card_id: CardId, path: RelPath) -> str:
        """Read a text file of the workspace (paths are confined to it)."""
        return lab.workspaces.read_file(card_id, path)

    @server.tool()
    async def nav_file_write(card_id: CardId, path: RelPath, text: str) -> FileInfo:
        """Write a text file in the workspace, e.g. plugins/probe.py (1 MB limit; voids an approval)."""
        return lab.workspaces.write_file(card_id, path, text)

    @server.tool(read_only=True)
    async def nav_components(kind: Annotated[str | None, Field(
            description="encoder, action_head, reward_term, filter or diagnostic; omit for all")] = None
                             ) -> list[components.ComponentInfo]:
        """List registered components (built-in and plugin) with their parameters."""
        return components.listing(kind)

    @server.tool(read_only=True)
    async def nav_anchors(scale: Literal["paper", "small"] = "paper") -> list[AnchorInfo]:
        """The five paradigm streams and their anchor configurations."""
        return [AnchorInfo(stream=s, scale=scale, config=anchor_config(s, scale)) for s in STREAMS]

    # -- envelope and review ---------------------------------------------------------------------

    @server.tool(read_only=True)
    async def nav_envelope_check(card_id: CardId) -> EnvelopeReport:
        """Check every pinned item of the fair-comparison envelope for this workspace: pass/fail and why."""
        return lab.envelope(card_id)

    @server.tool()
    async def nav_review(card_id: CardId, decision: Literal["approve", "reject"],
                         notes: Annotated[str, Field(min_length=1, description="what you checked and why")]) -> Review:
        """Approve or reject the workspace; an approval binds to its exact content and needs a passing envelope."""
        caller = current_caller()
        return lab.review(card_id, decision, notes, caller.role if caller else "unknown")

    @server.tool(read_only=True)
    async def nav_approval(card_id: CardId) -> ApprovalStatus:
        """Is the workspace approved, and is the approval still valid for its current content?"""
        return lab.approval(card_id)

    # -- jobs ------------------------------------------------------------------------------------

    @server.tool()
    async def nav_launch(card_id: CardId) -> Launched:
        """Launch an approved card: freezes its planning, then data -> train seed 1 -> evaluate seed 1 (jobs)."""
        return lab.launch(card_id)

    @server.tool()
    async def nav_launch_replicates(card_id: CardId, override: Annotated[bool, Field(
            description="operator only: launch even though seed 1 cratered")] = False) -> Launched:
        """Launch the remaining seeds once seed 1 is evaluated and did not crater."""
        caller = current_caller()
        if override and (caller is None or caller.role != "operator"):
            raise ToolError("only the operator may override a crater refusal; launch without override")
        return lab.launch_replicates(card_id, override=override)

    @server.tool()
    async def nav_relaunch(job_id: JobId) -> Job:
        """Relaunch a failed job; refused unless a debug note was appended to its card since it failed."""
        return lab.relaunch(job_id)

    @server.tool(read_only=True)
    async def nav_queue(state: Annotated[str | None, Field(description="queued, running, succeeded, failed, "
                                                                       "cancelled")] = None,
                        card_id: CardId | None = None, limit: Annotated[int, Field(ge=1, le=200)] = 20,
                        cursor: Annotated[str | None, Field(description="next_cursor of the previous page")] = None
                        ) -> QueuePage:
        """List jobs, newest first, a page at a time."""
        offset = int(cursor) if cursor and cursor.isdigit() else 0
        jobs, total = lab.queue.list(state=state, card_id=card_id, limit=limit, offset=offset)
        nxt = str(offset + limit) if offset + limit < total else None
        return QueuePage(jobs=jobs, total=total, next_cursor=nxt)

    @server.tool(read_only=True)
    async def nav_job_status(job_id: JobId) -> Job:
        """One job: state, attempts, progress (fraction, message, rate, ETA), result, error, artefacts."""
        lab.queue.reap()
        return lab.queue.get(job_id)

    @server.tool(read_only=True)
    async def nav_job_log(job_id: JobId, lines: Annotated[int, Field(ge=1, le=2000)] = 50) -> JobLog:
        """The last lines of a job's log."""
        job = lab.queue.get(job_id)
        return JobLog(job_id=job_id, state=job.state, lines=lab.queue.tail(job_id, lines))

    @server.tool(destructive=True)
    async def nav_job_cancel(job_id: JobId) -> Job:
        """Cancel a queued job, or end a running job's process group."""
        return lab.queue.cancel(job_id)

    # -- plots -----------------------------------------------------------------------------------

    @server.tool(read_only=True)
    async def nav_plot_profile(card_ids: Annotated[list[str], Field(min_length=1, max_length=8)]) -> Image:
        """PNG: the density-success profile of one or more cards against their stream's anchor."""
        from navlab.plots import density_profile_png

        cards = [lab.cards.get(c) for c in card_ids]
        anchor = lab.cards.get_stream(cards[0].header.stream).anchor
        path = density_profile_png(cards, anchor, server.lab.root / "runs" / "plots")
        return Image(path=path)

    # -- resources -------------------------------------------------------------------------------

    @server.mcp.resource("navlab://dashboard", mime_type="text/markdown")
    async def dashboard() -> str:
        """The queue, running jobs with progress, and the latest result per stream."""
        lab.queue.reap()
        return lab.dashboard()

    return server

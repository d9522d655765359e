"""kkanbu: the research-taste oracle, as MCP tools over `kkanbu.KkanbuStore`.

`kkanbu_answer`, `kkanbu_curious` and `kkanbu_ingest` sample the client's own LLM when the client declares sampling,
in both protocol eras (a `Resolve` parameter builds the prompt before the tool body runs); otherwise
the library's chain answers (a configured OpenAI-compatible endpoint, then the deterministic grounded answerer).
Started with ``--frozen SNAPSHOT`` the server answers from that snapshot and refuses every
learning tool.
"""

# No `from __future__ import annotations`: kkanbu_answer's Resolve(...) names a closure, which
# the SDK can only see in annotations evaluated at definition time.
from typing import Annotated, Any

import mcp_types as types
from mcp.server.auth.middleware.auth_context import get_access_token
from mcp.server.mcpserver import Context, Resolve, Sample
from mcp.server.mcpserver.exceptions import ToolError
from pydantic import BaseModel, Field

from kkanbu.curious import curious_request
from kkanbu.ingest import ingest_request
from kkanbu.errors import KkanbuError
from kkanbu.example import load_example
from kkanbu.llm import PresampledGenerator
from kkanbu.models import (
    AnswerResult, AuditResult, CorrectResult, CuriousTurn, Edge, EdgeSpec, ImportResult, LearnResult, LedgerEntry,
    NodeHistory, ProfileInfo, ProposalResult, RatifyResult, ReflectResult, SnapshotInfo, StatusResult,
)
from kkanbu.store import KkanbuStore
from servers.app import NodriftServer, ServerConfig
from servers.blocking import off_loop
from servers.consult_records import lab_citations
from servers.enforce import current_caller

DB = "kkanbu.db"

NodeId = Annotated[str, Field(min_length=1, max_length=100, description="a node id of the current profile")]
SessionId = Annotated[str | None, Field(description="continue this session; omit to start a new one")]
Confidence = Annotated[float, Field(ge=0.0, le=1.0, description="how sure the person is, from 0 to 1")]
ProfileName = Annotated[str, Field(min_length=1, max_length=64, description="whose profile: a person's name")]


class ExportedProfile(BaseModel):
    kind: str = Field(description="'profile' or 'snapshot'")
    data: dict[str, Any] = Field(description="the JSON document; kkanbu_import takes it back")


def _selector() -> str:
    """Whose profile selection a call reads and sets: over HTTP the bearer token (one per agent; it
    survives the stateless 2026-07-28 era, which has no MCP session), else the process, which over
    stdio or in-process serves one caller."""
    token = get_access_token()
    return token.client_id if token is not None else ""


class Oracle:
    """The server's store and each caller's current profile (chosen by `kkanbu_of_who`, or the snapshot).

    Interview and answer sessions live in the profile's database, not here; the selection is the only
    per-caller state the process holds, so two agents on one HTTP server never answer from each
    other's profile.
    """

    def __init__(self, store: KkanbuStore, frozen: str | None):
        self.store = store
        self._selected: dict[str, str] = {}
        self.frozen = store.open_snapshot(frozen) if frozen else None

    @property
    def current(self) -> str | None:
        return self._selected.get(_selector())

    @current.setter
    def current(self, name: str) -> None:
        self._selected[_selector()] = name

    def profile(self, name: str | None = None):
        if self.frozen is not None:
            if name and name != self.frozen.name:
                raise ToolError(f"this server answers from frozen snapshot {self.frozen.name!r} only; "
                                f"profile {name!r} is not reachable here")
            return self.frozen
        name = name or self.current
        if name is None:
            names = self.store.profile_names()
            if len(names) != 1:
                raise ToolError(f"no profile selected; call kkanbu_of_who(name) first (existing profiles: "
                                f"{names or 'none'})")
            name = names[0]
        return self.store.profile(name)

    def require_learning(self) -> None:
        if self.frozen is not None:
            raise ToolError(f"this kkanbu server answers from frozen snapshot {self.frozen.name!r}; learning is "
                            "disabled. Start a server without --frozen to teach the profile.")

    def learning(self, name: str | None = None):
        """The profile for a learning call; refused on a frozen server."""
        self.require_learning()
        return self.profile(name)


def _sampling_declared(ctx: Context) -> bool:
    caps = ctx.client_capabilities
    return caps is not None and caps.sampling is not None


def _sample(request) -> Sample:
    """A library ``GenerationRequest`` as an MCP sampling request."""
    messages = [types.SamplingMessage(role=m["role"], content=types.TextContent(type="text", text=m["content"]))
                for m in request.messages]
    return Sample(messages, max_tokens=request.max_tokens, system_prompt=request.system,
                  metadata={"request_digest": request.digest()})


def _presampled(llm: "types.CreateMessageResult | None", digest: str | None) -> PresampledGenerator:
    """The client's sampled reply as the first generator of the library's chain (None: not offered)."""
    if llm is None:
        return PresampledGenerator(None, reason_if_missing="the client declared no sampling capability")
    text = llm.content.text if isinstance(llm.content, types.TextContent) else None
    return PresampledGenerator(text, request_digest=digest,
                               reason_if_missing="the client's sampling reply carried no text")


def build(config: ServerConfig) -> NodriftServer:
    server = NodriftServer("kkanbu", config, db=DB, agent_errors=(KkanbuError,),
                           instructions="The researcher's taste. Ask kkanbu_answer; the answer says how sure it is.")
    oracle = Oracle(KkanbuStore(server.lab.db(DB)), config.options.get("frozen"))

    def caller_role() -> str:
        caller = current_caller()
        return caller.role if caller else ""

    # -- profiles and snapshots --------------------------------------------------------------------

    @server.tool(idempotent=True, title="Select whose taste")
    async def kkanbu_of_who(name: ProfileName, create: Annotated[bool, Field(
            description="create the profile when it does not exist; false refuses an unknown name")] = True
                            ) -> ProfileInfo:
        """Select whose taste this server speaks for (creating the profile unless create=false)."""
        if oracle.frozen is not None:
            return oracle.profile(name).info()
        profile = await off_loop(oracle.store.of_who, name, create=create)
        oracle.current = name
        info = profile.info()
        return info.model_copy(update={"created": profile.created})

    @server.tool(title="Load the example profile")
    async def kkanbu_load_example(name: Annotated[str, Field(min_length=1, max_length=64, description=(
            "the profile name to load it under"))] = "example") -> ImportResult:
        """Load the shipped example profile (a researcher of navigation-policy generalisation)."""
        oracle.require_learning()
        result = await off_loop(load_example, oracle.store, name=name)
        oracle.current = result.profile
        return result

    @server.tool(title="Freeze a profile snapshot")
    async def kkanbu_freeze(name: Annotated[str, Field(max_length=200, description=(
            "a label for the snapshot; may be empty"))] = "") -> SnapshotInfo:
        """Freeze the current profile into an immutable snapshot (content hash, node and edge counts)."""
        return await off_loop(lambda: oracle.store.freeze(oracle.learning().name, name))

    @server.tool(read_only=True, title="List snapshots")
    async def kkanbu_snapshots() -> list[SnapshotInfo]:
        """List the snapshots of every profile."""
        return await off_loop(oracle.store.snapshots)

    @server.tool(read_only=True, title="Export a profile or snapshot")
    async def kkanbu_export(snapshot: Annotated[str | None, Field(description="a snapshot hash or prefix; omit "
                                                                              "for the current profile")] = None
                            ) -> ExportedProfile:
        """Export the current profile, or a snapshot, as JSON (kkanbu_import takes it back exactly)."""
        if snapshot:
            return ExportedProfile(kind="snapshot", data=await off_loop(oracle.store.export_snapshot, snapshot))
        return ExportedProfile(kind="profile", data=await off_loop(lambda: oracle.store.export(oracle.profile().name)))

    @server.tool(title="Import a profile or snapshot")
    async def kkanbu_import(data: Annotated[dict[str, Any], Field(description=(
            "the 'data' of a kkanbu_export result, unchanged"))],
                            name: Annotated[str | None, Field(max_length=64, description=(
                                "import under this profile name; omit for the exported one"))] = None
                            ) -> ImportResult:
        """Import a profile or snapshot exported by kkanbu_export (a snapshot is checked against its hash)."""
        oracle.require_learning()
        return await off_loop(lambda: oracle.store.import_(data, name=name))

    # -- teaching ----------------------------------------------------------------------------------

    @server.tool(title="Teach a conviction")
    async def kkanbu_learn(
        content: Annotated[str, Field(min_length=1, description="the stance, in the person's words")],
        why: Annotated[str, Field(description="the reason behind it")] = "",
        node_type: Annotated[str, Field(description="value, reasoning, pattern, preference, observation, flag, "
                                                    "correction or debug_learning")] = "value",
        confidence: Confidence = 0.8,
        edges: Annotated[list[EdgeSpec], Field(description="edges from the new node to existing ones")] = [],  # noqa: B006
        metadata: Annotated[dict[str, Any] | None, Field(description="free-form extra fields kept with the node")
                            ] = None,
    ) -> LearnResult:
        """Teach a conviction the person states; it enters the graph as active, with optional edges."""
        return await off_loop(lambda: oracle.learning().learn(content, why, node_type, confidence, edges=edges,
                                                              metadata=metadata))

    @server.tool(title="Link two nodes")
    async def kkanbu_link(source_id: NodeId, target_id: NodeId,
                          relation_type: Annotated[str, Field(description="supports, derives_from, refines, "
                                                              "generalizes, exemplifies, challenges, contradicts")],
                          weight: Annotated[float, Field(gt=0, le=10, description="how strong the relation is")] = 1.0,
                          context: Annotated[str, Field(description="when or why the relation holds")] = "") -> Edge:
        """Connect two nodes of the current profile with a typed, weighted edge."""
        return await off_loop(lambda: oracle.learning().link(source_id, target_id, relation_type, weight, context))

    async def sample_curious(reply: str | None, session_id: str | None, finish: bool, ctx: Context
                             ) -> Sample | None:
        # The next question (or the distillation) sampled from the client's LLM, as for answers.
        if not _sampling_declared(ctx):
            return None
        try:
            request = curious_request(oracle.learning(), session_id, reply or "", finish)
        except (KkanbuError, ToolError):
            return None  # the tool body raises the same error with its message
        return _sample(request)

    @server.tool(title="Socratic interview")
    async def kkanbu_curious(
        reply: Annotated[str | None, Field(description="the person's answer to the last question")] = None,
        session_id: SessionId = None,
        finish: Annotated[bool, Field(description="end the interview and distil pending proposals")] = False,
        llm: Annotated[types.CreateMessageResult | None, Resolve(sample_curious)] = None,
    ) -> CuriousTurn:
        """Socratic interview: without session_id, find a gap and ask one deep question; with a reply, drill deeper
        (the depth follows what the replies reach: value, identity, formative)."""
        profile = oracle.learning()
        if session_id is not None and reply is None and not finish:
            raise ToolError("kkanbu_curious with a session_id needs the person's reply (or finish=true)")
        generator = _presampled(llm, curious_request(profile, session_id, reply or "", finish).digest()
                                if llm is not None else None)
        if session_id is None:
            return await off_loop(profile.curious_start, role=caller_role() or "operator", llm=generator)
        return await off_loop(profile.curious_reply, session_id, reply or "", finish=finish, llm=generator)

    @server.tool(title="Ratify pending proposals")
    async def kkanbu_ratify(accept: Annotated[list[NodeId], Field(description=(
            "pending node ids that enter the graph"))] = [],  # noqa: B006  (pydantic copies defaults)
                            reject: Annotated[list[NodeId], Field(description=(
                                "pending node ids to reject"))] = [],  # noqa: B006
                            confidence: Annotated[dict[str, Confidence] | None, Field(description=(
                                "node id -> the confidence an accepted node enters with"))] = None) -> RatifyResult:
        """Accept or reject pending proposals (from interviews, ingest, distillation); nothing enters unratified."""
        return await off_loop(lambda: oracle.learning().ratify(accept, reject, confidence or {}))

    async def sample_ingest(document: str, ctx: Context, title: str = "", max_nodes: int = 12) -> Sample | None:
        # The extraction sampled from the client's LLM, as for answers; none where ingest asks no LLM.
        if not _sampling_declared(ctx):
            return None
        try:
            request = await off_loop(ingest_request, oracle.learning(), document, title, max_nodes)
        except (KkanbuError, ToolError):
            return None  # the tool body raises the same error with its message
        return None if request is None else _sample(request)

    @server.tool(title="Ingest a document")
    async def kkanbu_ingest(document: Annotated[str, Field(min_length=1, description="the text or Markdown")],
                            title: Annotated[str, Field(max_length=300, description="the document's title")] = "",
                            max_nodes: Annotated[int, Field(ge=1, le=50, description=(
                                "at most this many proposals"))] = 12,
                            llm: Annotated[types.CreateMessageResult | None, Resolve(sample_ingest)] = None,
                            ) -> ProposalResult:
        """Extract candidate stances from a text or Markdown document as pending proposals to ratify."""
        def run() -> ProposalResult:
            profile = oracle.learning()
            request = ingest_request(profile, document, title, max_nodes) if llm is not None else None
            return profile.ingest(document, title=title, max_nodes=max_nodes,
                                  llm=_presampled(llm, request.digest() if request else None))

        return await off_loop(run)

    @server.tool(destructive=True, title="Revise or retract a node")
    async def kkanbu_correct(
        node_id: NodeId,
        content: Annotated[str | None, Field(description="the revised stance; omit to keep it")] = None,
        why: Annotated[str | None, Field(description="the revised reason; omit to keep it")] = None,
        confidence: Confidence | None = None,
        node_type: Annotated[str | None, Field(description="the revised node type; omit to keep it")] = None,
        reason: Annotated[str, Field(description="why the node is revised")] = "",
        retract: Annotated[bool, Field(description="withdraw the node instead of revising it")] = False,
    ) -> CorrectResult:
        """Revise a node by superseding it (the old one is kept and linked), or retract it."""
        profile = oracle.learning()
        if retract:
            return await off_loop(profile.retract, node_id, reason)
        return await off_loop(profile.correct, node_id, content=content, why=why, confidence=confidence,
                              node_type=node_type, reason=reason)

    # -- asking ------------------------------------------------------------------------------------

    async def sample_answer(question: str, session_id: str | None, ctx: Context,
                            options: list[str] | None = None) -> Sample | None:
        # Built before the tool body runs, so it works in both eras; None means "no sampling".
        if not _sampling_declared(ctx):
            return None
        try:
            request = oracle.profile().answer_request(question, session_id, options)
        except (KkanbuError, ToolError):
            return None  # the tool body raises the same error with its message
        return _sample(request)

    @server.tool(title="Ask kkanbu")
    async def kkanbu_answer(
        question: Annotated[str, Field(min_length=1, description="the question, in plain words")],
        session_id: SessionId = None,
        stream: Annotated[str, Field(max_length=64, description="the research stream asking, for the ledger")] = "",
        options: Annotated[list[str] | None, Field(
            max_length=20, description="candidates you are choosing between (axes, designs, diagnostics, "
                                       "search terms); returned ranked in ranked_options")] = None,
        llm: Annotated[types.CreateMessageResult | None, Resolve(sample_answer)] = None,
    ) -> AnswerResult:
        """Answer in the person's voice from their taste graph, with a fused confidence and the nodes used.
        With options, also rank them: score, supporting / opposing node ids, why; abstains where no stance applies."""
        profile = oracle.profile()
        digest = profile.answer_request(question, session_id, options).digest() if llm is not None else None
        generator = _presampled(llm, digest)
        return await profile.answer_async(question, session_id, role=caller_role(), stream=stream, llm=generator,
                                          options=options)

    # -- reading -----------------------------------------------------------------------------------

    @server.tool(read_only=True, title="A node's history")
    async def kkanbu_history(node_id: NodeId) -> NodeHistory:
        """A node's versions and events (corrections, retractions, ratification)."""
        return await off_loop(lambda: oracle.profile().history(node_id))

    @server.tool(read_only=True, title="Contradictions and tensions")
    async def kkanbu_reflect() -> ReflectResult:
        """Surface contradictions and tensions: opposing edges, stances that pull apart, shaky support."""
        return await off_loop(lambda: oracle.profile().reflect())

    @server.tool(read_only=True, title="Profile status")
    async def kkanbu_status() -> StatusResult:
        """Counts by node and edge type, confidence histogram, pending proposals, sessions, snapshot in use."""
        return await off_loop(lambda: oracle.profile().status())

    @server.tool(read_only=True, title="Audit the advice ledger")
    async def kkanbu_audit(session_id: SessionId = None,
                           stream: Annotated[str | None, Field(max_length=64, description=(
                               "only this research stream's answers; omit for all"))] = None) -> AuditResult:
        """The advice ledger's audit: answers that contradict earlier answers on shared nodes, flagged advice, and
        what became of each consult the lab's cards cite (followed or ignored, the card's verdict), per stream."""
        def audit() -> AuditResult:
            cited, source = lab_citations(server.lab.root)
            return oracle.profile().audit(session_id=session_id, stream=stream, citations=cited, source=source)

        return await off_loop(audit)

    @server.tool(read_only=True, title="The advice ledger")
    async def kkanbu_ledger(limit: Annotated[int, Field(ge=1, le=500, description="entries per page")] = 50,
                            offset: Annotated[int, Field(ge=0, description="entries to skip, newest first")] = 0
                            ) -> list[LedgerEntry]:
        """Every answer given, newest first (question, caller role, session, nodes, confidences); page by offset."""
        return await off_loop(lambda: oracle.profile().ledger(limit, offset))

    return server

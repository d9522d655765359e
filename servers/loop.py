"""`nodrift loop`: a scripted headless run of the research loop, every role a real MCP client.

Each role talks to servers started for that role over stdio (`nodrift serve <server> --role R`), so
the manifest is enforced by the servers exactly as for any other client; every hand-off, refusal
and record is real. The scripted choices are deliberately simple:

- websearcher: one synthesis note per batch; in the with-kkanbu arm it passes its candidate search
  terms (`SEARCH_TERMS`) as options and the note lists them in kkanbu's order with the answer.
  (No web access here: the note says so.)
- brainstormer: ranks the stream's candidate single-axis changes (`AXES`): in the with-kkanbu arm
  by kkanbu's ranking (`pick_axis`), without kkanbu by what the stream has not tried
  (`untried_first`); the proposal states the change, how it was ranked and quotes kkanbu's answer as
  advice with its ledger id.
- experiment-starter: transcribes the proposal; the clause is the preregistration standard: the
  lower bound of the 95 % bootstrap CI of (composite − reference) above zero (reference: the stream
  anchor for the first card, the parent card after it; its seed count recorded in the prose).
- experiment-builder: sets the axis with `nav_config_set` (and, once, tries kkanbu: refused).
- code-reviewer: diff + envelope, then approves (or rejects with the failures).
- maintainer: launches, walks the queue, launches replicates unless seed 1 cratered.
- initial analyzer: the composite against the reference with the interval of the difference, which
  densities moved and which failure rate changed, as Markdown tables (`servers.loop_text`).
- mechanism-analyzer: three rounds with built-in diagnostics (failure modes, actions, LiDAR
  sensitivity; in the with-kkanbu arm each round passes the diagnostics left as options and runs
  kkanbu's top-ranked one), each a short table and a reading of its numbers (kkanbu's words only as
  quoted advice); then the register turn, whose open question follows from the numbers (the density
  the change hurt most, else the failure mode that grew).
- the next batch answers the previous card's open question.

With `agents="llm"` (`--agents llm`), every role above is an LLM tool-calling agent instead
(`servers/agents/batch_tasks.py` says what each is asked and how its answer is checked): the model
writes the synthesis note, picks the axis and writes the proposal, writes the card's prediction and
clause prose (the clause's fields are the standard's), builds the change, approves or rejects it with
its reason (a rejection goes back to the builder, `BUILD_ROUNDS` at most), launches, and writes the
narrative, the analysis rounds and the register turn; the flow around them stays as here, and the
ids it hands on (note, card, jobs) are read from the records.

Before the first batch, the operator evaluates the stream's anchor configuration once (one seed)
and records it as the stream's anchor, so every verdict has a reference; one seed leaves its seed
spread unknown, and the anchor record and every clause say so.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AsyncExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcp import Client, StdioServerParameters

from navlab.lab import launcher, streams
from navlab.lab.processes import child_env, stop_all
from servers import loop_text
from servers.agents import batch_tasks as tasks
from servers.errors import ServersError
from servers.roles import load_manifest


#: Candidate single-axis changes per stream: (config key, new value, why it is a fair probe), cheaper
#: first: where kkanbu's ranking ties (no stance bears on several), the cheaper change is tried first
#: (on a CPU the attention encoder trains ~15x and evaluates ~6x slower than the MLP).
AXES: dict[str, list[tuple[str, Any, str]]] = {
    "pil-control": [
        ("trainer.learning_rate", 3e-4, "a lower learning rate may fit the rare dense-forest states better"),
        ("dataset.maf", 0.0, "stop-and-rotate demonstrations show more recoveries in clutter"),
        ("trainer.batch_size", 512, "larger batches average over more dense-forest states"),
        ("network.encoder", "attention", "attending over beams may expose the nearest obstacle directly"),
    ],
    "pil-trajectory": [
        ("trainer.learning_rate", 1e-3, "a lower learning rate than the paper's 5e-3"),
        ("network.encoder", "attention", "attending over beams"),
    ],
    "iql": [("trainer.expectile", 0.9, "a more optimistic value"), ("trainer.beta", 1.0, "softer AWR weights")],
    "ppo": [("trainer.entropy_coef", 0.01, "more exploration"), ("reward.smoothness", -0.5, "gentler smoothing")],
    "ppo-privileged": [("trainer.entropy_coef", 0.01, "more exploration")],
    "dagger": [("trainer.beta_decay", 0.75, "the student takes over later: more expert-driven corrections"),
               ("trainer.rounds", 4, "more rounds of on-policy states relabelled by the expert")],
    # the streams beyond the paradigm anchors (navlab.lab.streams), each inside its written scope
    "hybrid-imitation": [("paradigm", "dagger", "relabel the states the BC student visits (DAgger on PIL control)"),
                         ("dataset.maf", 0.0, "stop-and-rotate demonstrations show more recoveries in clutter")],
    "hybrid-offline-rl": [("paradigm", "pil-control", "plain behaviour cloning on the IQL demonstrations"),
                          ("trainer.expectile", 0.9, "a more optimistic value")],
    "hybrid-teacher-student": [("trainer.beta_decay", 0.75, "the student takes over later"),
                               ("trainer.rounds", 4, "more rounds relabelled by the privileged teacher")],
    "tuning": [("trainer.learning_rate", 3e-4, "a lower learning rate"),
               ("trainer.batch_size", 512, "larger batches average over more dense-forest states")],
    "new-paradigm": [("network.history", 1, "a policy that reads one past command instead of three"),
                     ("network.encoder", "attention", "attending over beams may expose the nearest obstacle")],
}
DIAGNOSTIC_EPISODES = {"tiny": 2, "small": 10, "paper": 50}
STOP_GRACE_S = 30.0  # after a stop signal, the clean-up's time before the loop stops its worker and exits
BUILD_ROUNDS = 3  # build -> review rounds before a card that is never approved stops the run
DIAGNOSTIC_KEYWORDS = [("failure", "failure modes per density"), ("action", "the action distribution"),
                       ("sensitiv", "LiDAR-to-command sensitivity")]
#: the websearcher's candidate search terms, ranked by kkanbu in the with-kkanbu arm
SEARCH_TERMS = ["generalisation of navigation policies across obstacle density",
                "failure analysis of LiDAR-based navigation policies",
                "imitation learning with recovery data (DAgger, DART)",
                "hyperparameter tuning and sweeps",
                "attention encoders over LiDAR beams"]


class LoopError(ServersError):
    """A step of the loop failed in a way the script cannot recover from."""


@dataclass
class LoopConfig:
    lab: Path
    stream: str = "pil-control"
    batches: int = 1
    arm: str = "with-kkanbu"
    scale: str = "small"
    replicates: bool = True
    kkanbu_snapshot: str | None = None  # the frozen profile every consult answers from
    diagnostic_episodes: int | None = None  # per density; default by scale (DIAGNOSTIC_EPISODES)
    poll_s: float = 2.0
    agents: str = "scripted"  # "llm": the roles of servers.agents.batch_tasks.LLM_ROLES are LLM agents
    model: str | None = None  # PROVIDER:MODEL for every LLM role (else the lab's llm.toml / environment)
    first_batch: int = 1  # a resumed run (`nodrift ablation`) continues numbering after the batches done
    previous: str | None = None  # the last registered card of a resumed run: its open question comes next
    anchor_from: Path | None = None  # another lab (the ablation's other arm) whose measured anchor this lab takes
    say: Callable[[str], None] = lambda text: print(text, file=sys.stderr, flush=True)


@dataclass
class Record:
    """What the run did: cards, consults, refusals observed, timings."""

    cards: list[str] = field(default_factory=list)
    consults: list[int] = field(default_factory=list)
    refusals: list[dict] = field(default_factory=list)
    steps: list[dict] = field(default_factory=list)
    agents: dict[str, str] = field(default_factory=dict)  # role -> "llm PROVIDER:MODEL" or "scripted"
    usage: dict[str, dict[str, Any]] = field(default_factory=dict)  # "batch N" -> role -> tool_loop.Usage


class Agent:
    """One role: an MCP client session per server it has tools on, each a `nodrift serve` subprocess."""

    def __init__(self, role: str, cfg: LoopConfig, stack: AsyncExitStack, record: Record):
        self.role, self.cfg, self.stack, self.record = role, cfg, stack, record
        self.clients: dict[str, Client] = {}

    async def client(self, server: str) -> Client:
        if server not in self.clients:
            params = StdioServerParameters(
                command=sys.executable, cwd=str(self.cfg.lab),
                args=["-m", "servers.cli", "serve", server, "--role", self.role, "--arm", self.cfg.arm,
                      "--lab", str(self.cfg.lab), "--log-level", "WARNING"]
                + (["--frozen", self.cfg.kkanbu_snapshot] if server == "kkanbu" and self.cfg.kkanbu_snapshot else []),
                env=child_env())
            self.clients[server] = await self.stack.enter_async_context(Client(params))
        return self.clients[server]

    async def attempt(self, server: str, tool: str, /, **arguments) -> tuple[bool, Any]:
        """Call a tool; (True, structured result) or (False, the error text the agent reads)."""
        result = await (await self.client(server)).call_tool(tool, arguments)
        if result.is_error:
            text = " ".join(getattr(c, "text", "") for c in result.content)
            if "not in the manifest" in text or "no role may call" in text:
                self.record.refusals.append({"role": self.role, "server": server, "tool": tool, "error": text})
            return False, text
        data = result.structured_content
        value = data["result"] if isinstance(data, dict) and set(data) == {"result"} else data
        if server == "kkanbu" and tool == "kkanbu_answer":  # every consult, a script's or an LLM agent's
            self.record.consults.append(value["ledger_id"])
        return True, value

    async def call(self, server: str, tool: str, /, **arguments) -> Any:
        ok, value = await self.attempt(server, tool, **arguments)
        if not ok:
            raise LoopError(f"{self.role} -> {tool} failed: {value}")
        return value


class Loop:
    def __init__(self, cfg: LoopConfig):
        if cfg.diagnostic_episodes is None:
            cfg.diagnostic_episodes = DIAGNOSTIC_EPISODES[cfg.scale]
        self.cfg = cfg
        self.record = Record()
        self.manifest = load_manifest()
        self.kkanbu = cfg.arm != "without-kkanbu" and "kkanbu" not in self.manifest.arms[cfg.arm].deny_servers
        self.models: dict = {}  # role -> servers.agents.providers.ProviderConfig, for the LLM-driven roles
        if cfg.agents == "llm":
            from servers.agents.providers import resolve

            self.models = {role: resolve(cfg.lab, role, spec=cfg.model) for role in tasks.LLM_ROLES}
        elif cfg.agents != "scripted":
            raise LoopError(f"--agents {cfg.agents!r}: choose 'scripted' or 'llm'")
        self.record.agents = {role: f"llm {self.models[role].spec}" if role in self.models else "scripted"
                              for role in self.manifest.roles}
        self.llm_agents: dict = {}

    # -- helpers ---------------------------------------------------------------------------------

    def say(self, text: str) -> None:
        self.cfg.say(f"[loop {time.strftime('%H:%M:%S')}] {text}")

    def stuck(self, worker: subprocess.Popen) -> None:
        """The stop's clean-up did not finish in STOP_GRACE_S (a server that does not close): say so, stop
        the worker, exit 130 as a stop does."""
        self.say(f"stopping: the clean-up did not finish in {STOP_GRACE_S:.0f} s; stopping the worker and exiting")
        stop_all([worker])
        os._exit(130)

    async def ask_kkanbu(self, agent: Agent, question: str, **extra) -> dict | None:
        if not self.kkanbu:
            return None
        answer = await agent.call("kkanbu", "kkanbu_answer", question=question, stream=self.cfg.stream, **extra)
        self.say(f"{agent.role} consulted kkanbu (ledger {answer['ledger_id']}, confidence "
                 f"{answer['confidence']:.2f}{', flagged' if answer['flagged'] else ''})")
        return answer

    async def run_llm(self, agent: Agent, batch: int, task: tuple[str, Any]) -> Any:
        """Run one task of an LLM-driven role; its token use is added to the record and the lab's log."""
        from servers.agents.tool_loop import LLMAgent, Usage

        if agent.role not in self.llm_agents:
            self.llm_agents[agent.role] = LLMAgent(agent, self.models[agent.role], self.manifest)
        text, check = task
        run = await self.llm_agents[agent.role].run(text, check)
        self.say(f"{agent.role} (llm {run.model}): {len(run.calls)} tool calls, {run.usage.requests} requests, "
                 f"{run.usage.input_tokens}+{run.usage.output_tokens} tokens")
        self.record.usage.setdefault(f"batch {batch}", {}).setdefault(agent.role, Usage()).add(run.usage)
        with open(self.cfg.lab / "agent-usage.jsonl", "a") as log:
            log.write(json.dumps({"ts": time.strftime("%Y-%m-%dT%H:%M:%S"), "stream": self.cfg.stream, "batch": batch,
                                  "arm": self.cfg.arm, "role": agent.role, "model": run.model,
                                  "tool_calls": len(run.calls), **asdict(run.usage)}) + "\n")
        return check

    async def wait_for(self, agent: Agent, job_ids: list[str]) -> list[dict]:
        """Poll jobs until each has ended; print progress as it changes."""
        last: dict[str, str] = {}
        while True:
            jobs = [await agent.call("navlab", "nav_job_status", job_id=j) for j in job_ids]
            for job in jobs:
                line = f"{job['kind']} {job['state']} {job['progress'].get('message') or ''}".strip()
                if last.get(job["id"]) != line:
                    last[job["id"]] = line
                    self.say(f"  {job['id']} {line}")
            if all(j["state"] in ("succeeded", "failed", "cancelled") for j in jobs):
                return jobs
            await asyncio.sleep(self.cfg.poll_s)

    # -- the run ---------------------------------------------------------------------------------

    async def run(self) -> Record:
        failure: Exception | None = None
        async with AsyncExitStack() as stack:
            # The worker (and so its job) dies with the loop: stopped on the way out (SIGTERM and Ctrl-C
            # unwind this stack), killed by the kernel if the loop itself is killed.
            worker = launcher.popen([sys.executable, "-m", "navlab.lab.jobs.worker", str(self.cfg.lab)],
                                    cwd=self.cfg.lab, env=child_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=open(self.cfg.lab / "worker.log", "ab"))
            stack.callback(stop_all, [worker])
            stack.enter_context(stop_on_signals(lambda: self.stuck(worker)))
            agents = {role: Agent(role, self.cfg, stack, self.record) for role in self.manifest.roles}
            try:
                await self.ensure_stream(agents["operator"])
                previous = self.cfg.previous
                for batch in range(self.cfg.first_batch, self.cfg.first_batch + self.cfg.batches):
                    previous = await self.batch(agents, batch, previous)
            except Exception as exc:
                # Raised through the open MCP clients, an error comes out wrapped once per client's task
                # group (an ExceptionGroup nested past what a traceback prints, the message lost): close
                # the sessions cleanly first, then raise the error itself.
                failure = exc
        if failure is not None:
            raise failure
        return self.record

    async def ensure_stream(self, operator: Agent) -> None:
        """The stream (its scope written) and its anchor: taken from `anchor_from`'s lab where that lab has
        measured it, else measured here by the anchor card, continued where a stop left it."""
        cfg = self.cfg
        ok, stream = await operator.attempt("cardstore", "stream_get", stream=cfg.stream)
        if ok and stream.get("anchor"):
            return
        if not ok:
            await operator.call("cardstore", "stream_create", spec={
                "name": cfg.stream, "paradigm": streams.STREAMS[cfg.stream],
                "scope": streams.scope_of(cfg.stream).model_dump(mode="json"),
                "description": f"the {cfg.stream} stream at {cfg.scale} scale"})
        if cfg.anchor_from is not None and await self.take_anchor(operator, Path(cfg.anchor_from)):
            return
        cid = f"{cfg.stream}-anchor"
        ok, card = await operator.attempt("cardstore", "card_get", card_id=cid)
        if ok:
            self.say(f"operator continues the unfinished anchor card {cid} (a stop left it)")
        else:
            self.say(f"operator evaluates the {cfg.stream} anchor ({cfg.scale} scale) to set the reference")
            card = await operator.call("cardstore", "card_create", spec={
                "stream": cfg.stream, "batch": 1, "title": "anchor configuration", "card_id": cid})
        if not card.get("design"):
            await operator.call("cardstore", "card_write_planning", card_id=cid,
                                motivation={"text": "Measure the stream's anchor so later cards have a reference."},
                                design={"axis": {"name": "none", "from": "anchor", "to": "anchor"},
                                        "seed_plan": {"seeds": [0], "staged": False}},
                                expectation={"prediction": "The anchor succeeds at low density.", "clause": {
                                    "prose": "The anchor beats 0 % success on average.", "metric": "composite",
                                    "comparator": ">", "threshold": 0.0, "reference": "none", "aggregation": "mean"}})
        if not (await operator.attempt("navlab", "nav_workspace_get", card_id=cid))[0]:
            await operator.call("navlab", "nav_workspace_create", card_id=cid, parent=f"anchor:{cfg.stream}@{cfg.scale}")
        if not (await operator.call("navlab", "nav_approval", card_id=cid))["approved"]:
            await operator.call("navlab", "nav_review", card_id=cid, decision="approve",
                                notes="the anchor configuration itself, unchanged")
        if (await operator.call("navlab", "nav_queue", card_id=cid, limit=200))["jobs"]:
            jobs = await self.resume_jobs(operator, cid)
        else:
            launched = await operator.call("navlab", "nav_launch", card_id=cid)
            jobs = await self.wait_for(operator, [j["id"] for j in launched["jobs"]])
        if any(j["state"] != "succeeded" for j in jobs):
            raise LoopError(f"the anchor run failed: {[(j['id'], j['error']) for j in jobs if j['error']]}")
        card = await operator.call("cardstore", "card_get", card_id=cid)
        stats = card["results"]["statistics"]
        profile = {str(k): v for k, v in stats["per_density_mean"].items()}
        n_seeds = stats["n_seeds"]
        sweeps = card["results"].get("sweeps") or {}  # the anchor is measured on the sweep its cards are
        on_report = sweeps.get("sweep") == "report"
        await operator.call("cardstore", "stream_set_anchor", stream=cfg.stream, anchor={
            "profile": profile, "seeds": n_seeds, "sweep": "report" if on_report else "search",
            "search_composite": sweeps.get("search_composite_mean") if on_report else None,
            "card_id": cid, "composite_sd": loop_text.composite_sd(stats),
            "failures": {str(d): f for d, f in loop_text.failure_rates(card["results"]["seeds"]).items()},
            "note": f"measured by card {cid} from {n_seeds} seed(s); "
                    + ("its seed spread is unknown" if n_seeds == 1 else "see the card for its seed spread")})
        self.say(f"anchor composite {stats['composite']['mean']:.1f}"
                 + (f" (report sweep; search {sweeps['search_composite_mean']:.1f})" if on_report else ""))

    async def take_anchor(self, operator: Agent, source: Path) -> bool:
        """Set this lab's anchor to the one `source`'s lab measured for the stream (same configuration, seed
        and report forests: the ablation's arms measure it once); False when `source` has none yet."""
        anchor = lab_anchor(source, self.cfg.stream)
        if anchor is None:
            return False
        record = anchor.model_dump(mode="json", exclude={"note"})
        await operator.call("cardstore", "stream_set_anchor", stream=self.cfg.stream, anchor={
            **record, "note": f"measured once for both arms by card {anchor.card_id or '(unrecorded)'} in lab "
                              f"{Path(source).resolve()} ({anchor.note})"})
        self.say(f"operator takes the {self.cfg.stream} anchor measured in {source} (composite {anchor.composite:.1f})")
        return True

    async def resume_jobs(self, operator: Agent, cid: str) -> list[dict]:
        """A stopped run's anchor jobs, relaunched unchanged oldest first (each after a debug note), then waited
        for. A dependent the worker failed meanwhile (its dependency was still failed) gets one more round."""
        relaunched: set[str] = set()
        for _ in range(2):
            jobs = sorted((await operator.call("navlab", "nav_queue", card_id=cid, limit=200))["jobs"],
                          key=lambda j: j["id"])
            state = {j["id"]: j["state"] for j in jobs}
            ended = [j for j in jobs if j["state"] in ("failed", "cancelled")]
            stopped = ended if not relaunched else [  # later rounds: only what failed for a dependency meanwhile
                j for j in ended if j["id"] not in relaunched
                and not any(state.get(d) in ("failed", "cancelled") for d in j["depends_on"])]
            for job in stopped:
                await operator.call("cardstore", "card_add_debug_note", card_id=cid, job_id=job["id"], text=(
                    f"The loop was stopped before job {job['id']} ({job['kind']}) ended ({job['error']}); it is "
                    "relaunched unchanged to finish the anchor."))
                await operator.call("navlab", "nav_relaunch", job_id=job["id"])
                state[job["id"]] = "queued"
                relaunched.add(job["id"])
            if stopped:
                self.say(f"operator relaunched {len(stopped)} stopped anchor job(s): {[j['id'] for j in stopped]}")
            done = await self.wait_for(operator, [j["id"] for j in jobs])
            if all(j["state"] == "succeeded" for j in done):
                return done
        return done

    async def batch(self, agents: dict[str, Agent], batch: int, previous: str | None) -> str:
        cfg, stream = self.cfg, self.cfg.stream
        self.say(f"batch {batch} of {cfg.first_batch + cfg.batches - 1} ({stream}, arm {cfg.arm})")
        prior = (await agents["brainstormer"].call("cardstore", "card_get", card_id=previous)) if previous else None
        open_question = prior["register_turn"]["open_question"] if prior and prior.get("register_turn") else None

        # Planning: websearcher -> brainstormer.
        searcher = agents["websearcher"]
        if "websearcher" in self.models:
            known = {n["note_id"] for n in await searcher.call("cardstore", "note_list", stream=stream)}
            check = await self.run_llm(searcher, batch, tasks.websearch(searcher, stream, batch, open_question,
                                                                        self.kkanbu, known))
            note = {"note_id": check.note_id}
        else:
            terms = await self.ask_kkanbu(searcher, f"For the {stream} stream, which search terms next? "
                                                    f"Open question: {open_question or 'none yet'}",
                                          options=SEARCH_TERMS)
            note = await searcher.call("cardstore", "note_write", stream=stream, note={
                "kind": "synthesis", "title": f"batch {batch} synthesis",
                "text": ("Scripted run without web access: no literature was fetched. "
                         + (f"kkanbu (ledger {terms['ledger_id']}) ranked the search terms: "
                            + "; ".join(f"{r['option']} ({r['score']:+.2f}{', no stance' if r['abstained'] else ''})"
                                        for r in terms["ranked_options"]) + f". It said: {terms['answer']}"
                            if terms else "Without kkanbu, the search stops after one round."))})
        tried = await self.tried_axes(agents["brainstormer"])
        ranked = untried_first(AXES[stream], tried)
        candidates = [a for a in ranked if a[0] not in tried] or ranked
        listing = "; ".join(f"{k} -> {v} ({why})" for k, v, why in candidates)
        if "brainstormer" in self.models:
            check = await self.run_llm(agents["brainstormer"], batch, tasks.brainstorm(
                agents["brainstormer"], stream, batch, note["note_id"], open_question, candidates, self.kkanbu,
                f"brainstormer (llm {self.models['brainstormer'].spec})"))
            axis, proposal = check.chosen[0], {"proposal_id": check.chosen[1]}
        else:
            advice = await self.ask_kkanbu(agents["brainstormer"], (
                f"Context: synthesis note {note['note_id']}; open question: {open_question or 'none'}. Which single "
                f"change is most worth testing next for generalisation across density, and why? Candidates: "
                f"{listing}"), options=[axis_option(a) for a in candidates])
            axis = pick_axis(candidates, advice)
            text = loop_text.proposal_text(axis, advice, tried)
            proposal = await agents["brainstormer"].call("cardstore", "proposal_write", stream=stream, proposal={
                "text": text, "consult_id": f"kkanbu-{advice['ledger_id']}" if advice else None,
                "author": "brainstormer (scripted)"})

        # Experiment: starter -> builder -> reviewer -> maintainer.
        parent_card = previous if previous and prior and prior.get("results", {}).get("statistics") else None
        starter = agents["experiment-starter"]
        reference = await self.reference(starter, prior if parent_card else None)
        cid = await self.start_card(starter, batch, axis, proposal["proposal_id"], parent_card, reference,
                                    previous, open_question)
        self.record.cards.append(cid)
        await self.build_and_review(agents, batch, cid, axis)
        maintainer = agents["maintainer"]
        await self.launch(maintainer, batch, cid, reference)
        card = await maintainer.call("cardstore", "card_get", card_id=cid)
        if not card["results"]["seeds"]:
            raise LoopError(f"card {cid} has no evaluated seed; see `nodrift audit` and the job logs")

        # Analysis: initial analyzer -> mechanism analyzer.
        stats = card["results"]["statistics"]
        profile = ", ".join(f"{float(d):.2f}: {s:.0f}%" for d, s in sorted(stats["per_density_mean"].items(),
                                                                           key=lambda kv: float(kv[0])))
        verdict = card["results"]["verdict"]
        if "experiment-initial-analyzer" in self.models:
            initial = agents["experiment-initial-analyzer"]
            await self.run_llm(initial, batch, tasks.initial_analysis(initial, cid))
        else:
            await agents["experiment-initial-analyzer"].call("cardstore", "card_write_narrative", card_id=cid,
                                                             text=loop_text.narrative(card, reference))
        analyzer = agents["mechanism-analyzer"]
        llm_analysis = "mechanism-analyzer" in self.models
        probes: list[dict] = []  # the diagnostics run for an LLM analyzer, which writes the rounds itself
        diagnostics = [c["name"] for c in await analyzer.call("navlab", "nav_components", kind="diagnostic")]
        order = list(DIAGNOSTIC_KEYWORDS)
        findings_so_far: list[str] = []
        for round_no in (1, 2, 3):
            probe_advice = None if llm_analysis else await self.ask_kkanbu(analyzer, (
                f"Card {cid} ({axis[0]} -> {axis[1]}): composite {stats['composite']['mean']:.1f}, profile {profile}. "
                f"Findings so far: {findings_so_far or 'none'}. Which behaviour should round {round_no} probe: "
                + ", ".join(label for _, label in order) + "?"), options=[label for _, label in order])
            order = probe_order(order, probe_advice)
            keyword, label = order.pop(0)
            name = next((d for d in diagnostics if keyword in d), None)
            if name is None:
                raise LoopError(f"no built-in diagnostic matching {keyword!r}; registered: {diagnostics}")
            # no train_job: navlab finds the seed's own (one job may have trained several seeds)
            job = await analyzer.call("navlab", "nav_diagnose", card_id=cid, seed=card["results"]["seeds"][0]["seed"],
                                      diagnostic=name, params={"episodes": cfg.diagnostic_episodes})
            [done] = await self.wait_for(analyzer, [job["id"]])
            if llm_analysis:
                probes.append({"round": round_no, "label": label, "diagnostic": name, "job_id": job["id"]})
                continue
            result = await analyzer.call("navlab", "nav_diagnostic_result", job_id=job["id"])
            numbers = (result.get("result") or {}).get("result", result)
            analysis = loop_text.analysis_round(round_no, label, name, job["id"], cfg.diagnostic_episodes, numbers,
                                                probe_advice)
            findings_so_far.append(f"{label}: {loop_text.diagnostic_reading(name, numbers)}")
            await analyzer.call("cardstore", "card_write_analysis", card_id=cid, round=analysis)
        if llm_analysis:
            await self.run_llm(analyzer, batch, tasks.mechanism_analysis(analyzer, cid, probes))
            self.say(f"card {cid} registered: verdict {verdict['verdict']}")
            return cid
        gap = await self.ask_kkanbu(analyzer, (
            f"Card {cid} is analysed: {'; '.join(findings_so_far)}. Which open gap defines the next direction, and "
            "which diagnostics merit promotion?"))
        card = await analyzer.call("cardstore", "card_get", card_id=cid)
        direction = f"Answer the open question on {axis[0]} first; then the next untried candidate axis."
        await analyzer.call("cardstore", "card_register", card_id=cid, turn={
            "open_question": loop_text.open_question(axis[0], card, reference),
            "next_direction": direction + (f" {loop_text.advice_line(gap)}" if gap else ""),
            "consult_id": f"kkanbu-{gap['ledger_id']}" if gap else None})
        self.say(f"card {cid} registered: verdict {verdict['verdict']}")
        return cid

    async def start_card(self, starter: Agent, batch: int, axis: tuple[str, Any, str], proposal_id: str,
                         parent_card: str | None, reference: loop_text.Reference, previous: str | None,
                         open_question: str | None) -> str:
        """The starter creates the card, its workspace and its planning; returns the card id."""
        cfg, stream = self.cfg, self.cfg.stream
        spec = {"stream": stream, "batch": batch + 1, "title": f"{axis[0]} -> {axis[1]}",
                "parent": parent_card or "anchor", "arm": cfg.arm, "proposal_id": proposal_id}
        workspace_parent = parent_card or f"anchor:{stream}@{cfg.scale}"
        clause = loop_text.ci_clause(reference)
        if "experiment-starter" in self.models:
            check = await self.run_llm(starter, batch, tasks.start(
                starter, spec, axis[:2], workspace_parent, clause, reference.spread_note,
                await tasks.card_ids(starter, stream), previous if open_question else None))
            return check.card_id
        cid = (await starter.call("cardstore", "card_create", spec=spec))["card_id"]
        workspace = await starter.call("navlab", "nav_workspace_create", card_id=cid, parent=workspace_parent)
        old = workspace["config"]
        for part in axis[0].split("."):
            old = old.get(part) if isinstance(old, dict) else None
        old = "(the trainer's default)" if old is None else old
        await starter.call("cardstore", "card_write_planning", card_id=cid, motivation={
            "text": f"Proposal {proposal_id}: {axis[2]}.", "builds_on": [previous] if previous else [],
            "open_question_of": previous if open_question else None,
        }, design={"axis": {"name": axis[0], "from": json.dumps(old), "to": json.dumps(axis[1])},
                   "parent_config": workspace_parent,
                   "config_diff": f"{axis[0]}: {json.dumps(old)} -> {json.dumps(axis[1])}",
                   "seed_plan": {"seeds": [0, 1, 2], "staged": True}},
            expectation={"prediction": f"Changing {axis[0]} raises the mean composite over the {reference.kind} "
                                       f"({reference.composite:.2f}).", "clause": clause})
        return cid

    async def build_and_review(self, agents: dict[str, Agent], batch: int, cid: str, axis: tuple[str, Any, str]) -> None:
        """Build, then review; a rejection goes back to the builder with the reviewer's notes, at most
        `BUILD_ROUNDS` times; the card is never launched without an approval."""
        builder, reviewer = agents["experiment-builder"], agents["code-reviewer"]
        notes = None
        for _ in range(BUILD_ROUNDS):
            if "experiment-builder" in self.models:
                await self.run_llm(builder, batch, tasks.build(builder, cid, axis[:2], notes))
            else:
                await builder.call("navlab", "nav_config_set", card_id=cid, changes={axis[0]: axis[1]})
                if batch == 1:
                    ok, _ = await builder.attempt("kkanbu", "kkanbu_answer", question="Is this build good?")
                    self.say(f"experiment-builder tried kkanbu: {'allowed?!' if ok else 'refused'}")
            if "code-reviewer" in self.models:
                known = await tasks.latest_review(reviewer, cid)
                check = await self.run_llm(reviewer, batch, tasks.review(reviewer, cid, known))
                status = check.status
            else:
                status = await self.scripted_review(reviewer, cid, axis)
            latest = status["latest"]
            self.say(f"code-reviewer: {latest['decision']} ({latest['notes'][:200]})")
            if status["approved"]:
                return
            notes = latest["notes"]
            if "experiment-builder" not in self.models:
                break  # a scripted builder would build the same again
        raise LoopError(f"card {cid} was not approved by review: {notes}")

    async def scripted_review(self, reviewer: Agent, cid: str, axis: tuple[str, Any, str]) -> dict:
        diff = await reviewer.call("navlab", "nav_workspace_diff", card_id=cid)
        envelope = await reviewer.call("navlab", "nav_envelope_check", card_id=cid)
        if not envelope["passed"] or [d["key"] for d in diff] != [axis[0]]:
            failures = [c["why"] for c in envelope["checks"] if not c["passed"]]
            await reviewer.call("navlab", "nav_review", card_id=cid, decision="reject",
                                notes=f"diff {[d['key'] for d in diff]}; envelope failures {failures}")
        else:
            await reviewer.call("navlab", "nav_review", card_id=cid, decision="approve",
                                notes=f"diff is exactly {axis[0]}; all {len(envelope['checks'])} envelope checks pass")
        return await reviewer.call("navlab", "nav_approval", card_id=cid)

    async def launch(self, maintainer: Agent, batch: int, cid: str, reference: loop_text.Reference) -> None:
        """The maintainer launches seed 1, the flow waits for its jobs, then replicates unless it cratered."""
        if "maintainer" in self.models:
            check = await self.run_llm(maintainer, batch, tasks.launch(maintainer, cid))
            job_ids = check.job_ids
        else:
            launched = await maintainer.call("navlab", "nav_launch", card_id=cid)
            job_ids = [j["id"] for j in launched["jobs"]]
        self.say(f"maintainer launched {cid}: {len(job_ids)} jobs")
        await self.wait_for(maintainer, job_ids)
        if not self.cfg.replicates:
            return
        if "maintainer" in self.models:
            card = await maintainer.call("cardstore", "card_get", card_id=cid)
            seed1 = card["results"]["statistics"]["composite"]["mean"] if card["results"]["seeds"] else 0.0
            await self.run_llm(maintainer, batch, tasks.replicates(maintainer, cid, seed1, reference.composite))
            jobs = (await maintainer.call("navlab", "nav_queue", card_id=cid, limit=200))["jobs"]
            new = [j["id"] for j in jobs if j["id"] not in job_ids]
            if new:
                await self.wait_for(maintainer, new)
            else:
                self.say("replicates not launched")
            return
        ok, value = await maintainer.attempt("navlab", "nav_launch_replicates", card_id=cid)
        if ok:
            await self.wait_for(maintainer, [j["id"] for j in value["jobs"]])
        else:
            self.say(f"replicates not launched: {value}")

    async def tried_axes(self, agent: Agent) -> list[str]:
        """Axes this arm's cards of the stream already changed, oldest card first, once per card (the
        other arm's lineage stays unseen: the arms are independent runs, even when they share a lab)."""
        page = await agent.call("cardstore", "card_list", stream=self.cfg.stream, limit=500)
        tried = []
        for item in page["items"]:
            if item.get("arm") != self.cfg.arm:
                continue
            card = await agent.call("cardstore", "card_get", card_id=item["card_id"])
            if card.get("design"):
                tried.append(card["design"]["axis"]["name"])
        return tried

    async def reference(self, agent: Agent, parent: dict | None) -> loop_text.Reference:
        """What the card is compared with: the parent card's numbers, else the stream anchor's (with the
        anchor card's failure counts when the loop measured it)."""
        if parent is not None:
            stats = parent["results"]["statistics"]
            return loop_text.Reference(
                kind="parent", label=f"parent card {parent['card_id']}",
                profile={float(d): v for d, v in stats["per_density_mean"].items()}, seeds=stats["n_seeds"],
                composite_sd=loop_text.composite_sd(stats),
                failures=loop_text.failure_rates(parent["results"]["seeds"]))
        stream = await agent.call("cardstore", "stream_get", stream=self.cfg.stream)
        anchor = stream["anchor"]
        if anchor.get("card_id"):  # measured by a loop: its numbers are in the record (in both arms alike)
            return loop_text.Reference(
                kind="anchor", label=f"stream anchor (card {anchor['card_id']})",
                profile={float(d): v for d, v in anchor["profile"].items()}, seeds=anchor.get("seeds") or 1,
                composite_sd=anchor.get("composite_sd"),
                failures={float(d): f for d, f in (anchor.get("failures") or {}).items()})
        # an older record or a table anchor: the anchor card's results, where this lab has the card
        ok, card = await agent.attempt("cardstore", "card_get", card_id=f"{self.cfg.stream}-anchor")
        measured = ok and card["results"]["seeds"]
        return loop_text.Reference(
            kind="anchor", label=f"stream anchor (card {card['card_id']})" if measured else "stream anchor",
            profile={float(d): v for d, v in anchor["profile"].items()}, seeds=anchor.get("seeds") or 1,
            composite_sd=loop_text.composite_sd(card["results"]["statistics"]) if measured else None,
            failures=loop_text.failure_rates(card["results"]["seeds"]) if measured else {})


def lab_anchor(lab: Path, stream: str):
    """`stream`'s anchor record in `lab` (a `cards.models.StreamAnchor`), or None: no such stream or no anchor yet."""
    from cards.errors import UnknownStream
    from cards.lab_store import open_lab_store

    store = open_lab_store(lab)
    try:
        return store.get_stream(stream).anchor
    except UnknownStream:
        return None
    finally:
        store.close()


def untried_first(axes: list[tuple[str, Any, str]], tried: list[str]) -> list[tuple[str, Any, str]]:
    """The candidates ranked by what the stream has not tried: never-tried axes first (in list order),
    then the least often tried, ties broken by the one tried longest ago."""
    def rank(item: tuple[int, tuple[str, Any, str]]) -> tuple[int, int, int]:
        index, (key, _, _) = item
        last = max((i for i, t in enumerate(tried) if t == key), default=-1)
        return tried.count(key), last, index
    return [axis for _, axis in sorted(enumerate(axes), key=rank)]


def axis_option(axis: tuple[str, Any, str]) -> str:
    """The option kkanbu ranks for a candidate axis: the change itself, not its sales pitch (the
    pitch's words would match stances about the pitch, not about the change)."""
    return f"{axis[0]} -> {json.dumps(axis[1])}"


def pick_axis(candidates: list[tuple[str, Any, str]], advice: dict | None) -> tuple[str, Any, str]:
    """kkanbu's top-ranked candidate: the best one the profile supports, else the first no stance
    applies to (no evidence beats evidence against), else the least opposed; without a ranking, the
    first candidate."""
    ranked = (advice or {}).get("ranked_options") or []
    by_option = {axis_option(a): a for a in candidates}
    picks = ([r for r in ranked if not r["abstained"] and r["score"] > 0]
             + [r for r in ranked if r["abstained"]] + ranked)
    return next((by_option[r["option"]] for r in picks if r["option"] in by_option), candidates[0])


def probe_order(order: list[tuple[str, str]], advice: dict | None) -> list[tuple[str, str]]:
    """The diagnostics left, as kkanbu ranked their labels (best first); unchanged without a ranking."""
    ranked = [r["option"] for r in (advice or {}).get("ranked_options") or []]
    return sorted(order, key=lambda o: ranked.index(o[1]) if o[1] in ranked else len(ranked))


def freeze_profile(lab_root: Path, profile: str | None = None) -> str:
    """Freeze the lab's kkanbu profile (the only one, or `profile`) for a run; returns the snapshot hash."""
    from kkanbu.store import KkanbuStore

    store = KkanbuStore(lab_root / "kkanbu.db")
    names = store.profile_names()
    if profile is None:
        if len(names) != 1:
            raise LoopError(f"the with-kkanbu arm consults a frozen profile; this lab has profiles {names or 'none'}. "
                            "Load one (`nodrift kkanbu load-example`) or name it with --kkanbu-profile")
        profile = names[0]
    return store.freeze(profile, "loop").hash


@contextmanager
def stop_on_signals(on_stuck: Callable[[], Any]) -> Iterator[None]:
    """SIGTERM and Ctrl-C (SIGINT) cancel the running task, so the loop's clean-up (its worker, its
    servers) runs instead of the process vanishing with its children left behind. Should that clean-up
    itself hang (a server that does not close), `on_stuck` runs after STOP_GRACE_S from a timer thread."""
    loop, task = asyncio.get_running_loop(), asyncio.current_task()
    watchdogs: list[threading.Timer] = []

    def stop() -> None:
        task.cancel()
        watchdogs.append(threading.Timer(STOP_GRACE_S, on_stuck))
        watchdogs[-1].daemon = True
        watchdogs[-1].start()

    signals = (signal.SIGTERM, signal.SIGINT)
    try:
        for sig in signals:
            loop.add_signal_handler(sig, stop)
    except (RuntimeError, ValueError):  # not the main thread: whoever runs us owns the signals
        yield
        return
    try:
        yield
    finally:  # the servers opened inside this context are closed by now: what is left is bounded
        for sig in signals:
            loop.remove_signal_handler(sig)
        for watchdog in watchdogs:
            watchdog.cancel()


def run_loop(cfg: LoopConfig) -> Record:
    """Run the loop; SIGTERM or Ctrl-C stop it and its workers, then raise KeyboardInterrupt."""
    cfg.lab.mkdir(parents=True, exist_ok=True)
    try:
        return asyncio.run(Loop(cfg).run())
    except asyncio.CancelledError:
        raise KeyboardInterrupt from None

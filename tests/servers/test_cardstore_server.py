"""cardstore over MCP in-process: a card's whole lifecycle across the roles, in both eras."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from mcp import Client

from servers.app import ServerConfig
from cards.lab_store import ANCHORS_NAME as ANCHORS
from servers.cardstore import DB
from servers.cli import build_server
from tests.cards.cards_helpers import FORGER, PREDICTION_EDIT, planning, shell
from tests.servers.support import ERAS

pytestmark = pytest.mark.anyio

DENS = (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)
ANCHOR = {str(d): s for d, s in zip(DENS, (90, 80, 70, 60, 50, 40))}  # composite 530/9 = 58.89
PROV = {"job_id": "job-1", "checkpoint_hash": "ab" * 16, "eval_config_hash": "cd" * 16}


def seed_result(seed, success):
    return {"seed": seed, "densities": [{"density": d, "episodes": 100, "success": s, "collision": 100 - s}
                                        for d, s in zip(DENS, success)]}


class Lab:
    """One MCP server per role (built on first use), all on the same lab; a fresh client per call."""

    def __init__(self, path, era):
        self.path, self.era, self.servers = path, era, {}

    def client(self, role):
        if role not in self.servers:
            self.servers[role] = build_server("cardstore", ServerConfig.create(lab=self.path, role=role))
        return Client(self.servers[role].mcp, mode=self.era)

    async def call(self, role, tool, **arguments):
        async with self.client(role) as client:
            return await client.call_tool(tool, arguments)

    async def ok(self, role, tool, **arguments):
        result = await self.call(role, tool, **arguments)
        assert not result.is_error, result.content[0].text
        return result.structured_content


@pytest.mark.parametrize("era", ERAS)
@pytest.mark.slow
async def test_card_lifecycle_across_roles(lab, era):
    L = Lab(lab, era)
    await L.ok("operator", "stream_create", spec={"name": "pil-control", "paradigm": "PIL control",
                                                  "anchor": {"profile": ANCHOR}})
    await L.ok("websearcher", "note_write", stream="pil-control",
               note={"kind": "synthesis", "title": "DAgger", "text": "Covariate shift literature."})
    proposal = await L.ok("brainstormer", "proposal_write", stream="pil-control",
                          proposal={"text": "Raise action history to 5.", "consult_id": "c-1"})
    card = await L.ok("experiment-starter", "card_create",
                      spec={"stream": "pil-control", "batch": 1, "title": "history 5",
                            "proposal_id": proposal["proposal_id"]})
    cid = card["card_id"]
    await L.ok("experiment-starter", "card_write_planning", card_id=cid,
               motivation={"text": "History may disambiguate LiDAR aliasing."},
               design={"axis": {"name": "history", "from": "3", "to": "5"}, "seed_plan": {"seeds": [0, 1, 2]}},
               expectation={"prediction": "Composite rises by 1 point.", "clause": {
                   "prose": "falsified unless mean composite exceeds the anchor by 1", "metric": "composite",
                   "comparator": ">=", "threshold": 1.0, "reference": "anchor", "aggregation": "mean"}})
    frozen = await L.ok("operator", "card_freeze", card_id=cid)
    assert frozen["stage"] == "frozen" and frozen["planning_hash"]

    # Planning is immutable now, for the starter as for anyone.
    late = await L.call("experiment-starter", "card_write_planning", card_id=cid,
                        motivation={"text": "rewritten after the fact"})
    assert late.is_error and "immutable after freeze" in late.content[0].text

    await L.ok("experiment-builder", "card_add_build_note", card_id=cid, text="history=5 in config")
    await L.ok("experiment-debugger", "card_add_debug_note", card_id=cid, text="OOM; halved batch", job_id="job-1")
    for seed, success in ((0, [95, 85, 75, 65, 55, 45]), (1, [94, 84, 74, 64, 54, 44]), (2, [96, 86, 76, 66, 56, 46])):
        await L.ok("operator", "card_record_results", card_id=cid, result=seed_result(seed, success),
                   provenance=PROV)
    await L.ok("experiment-initial-analyzer", "card_write_narrative", card_id=cid, text="Up 5 points everywhere.")
    for n in (1, 2, 3):
        await L.ok("mechanism-analyzer", "card_write_analysis", card_id=cid, round={
            "round": n, "question": f"q{n}", "probes": ["failure modes"],
            "findings": [{"statement": "fewer collisions", "evidence": "collision 35% -> 30% at 0.08"}],
            "interpretation": "history smooths turning"})
    await L.ok("mechanism-analyzer", "card_register", card_id=cid,
               turn={"open_question": "Does history 8 help more?", "next_direction": "history 8"})

    final = await L.ok("websearcher", "card_get", card_id=cid)
    assert final["stage"] == "registered"
    assert final["results"]["verdict"]["verdict"] == "not_falsified"
    # Mean composite of the three seeds: every density +5 over the anchor, so 58.89 + 5 = 63.89.
    assert abs(final["results"]["statistics"]["composite"]["mean"] - (530 / 9 + 5)) < 1e-9
    progression = await L.ok("maintainer", "stream_progression", stream="pil-control")
    assert [r["card_id"] for r in progression["rows"]] == [cid]
    verify = await L.ok("code-reviewer", "card_verify", card_id=cid)
    assert verify["ok"]


@pytest.mark.parametrize("era", ERAS)
async def test_roles_cannot_write_outside_their_parts(lab, era):
    L = Lab(lab, era)
    await L.ok("operator", "stream_create", spec={"name": "iql", "paradigm": "IQL"})
    refusals = [
        ("experiment-starter", "card_record_results"),   # results come from navlab's evaluation
        ("experiment-builder", "card_write_analysis"),   # analysis is the mechanism-analyzer's
        ("experiment-builder", "card_add_debug_note"),   # debug notes are the debugger's
        ("brainstormer", "card_create"),                 # the starter transcribes
        ("maintainer", "card_freeze"),                   # navlab's launch freezes
    ]
    for role, tool in refusals:
        result = await L.call(role, tool, card_id="iql-b1")
        assert result.is_error and f"role {role!r}" in result.content[0].text, (role, tool)


CLAUSE = {"prose": "falsified unless mean composite exceeds the anchor by 1", "metric": "composite",
          "comparator": ">=", "threshold": 1.0, "reference": "anchor", "aggregation": "mean"}
PLAN = {"motivation": {"text": "History may disambiguate LiDAR aliasing."},
        "design": {"axis": {"name": "history", "from": "3", "to": "5"}, "seed_plan": {"seeds": [0, 1, 2]}},
        "expectation": {"prediction": "Composite rises by 1 point.", "clause": CLAUSE}}
MEGABYTE = "x" * (1 << 20)

# (case, role, tool, arguments, words the error must contain); "planning" / "frozen" / "evaluated" stand
# for the card in that stage.
BAD_INPUT = [
    ("planning after freeze", "experiment-starter", "card_write_planning",
     {"card_id": "frozen", "motivation": {"text": "rewritten"}}, ["immutable after freeze"]),
    ("results before freeze", "operator", "card_record_results",
     {"card_id": "planning", "result": seed_result(0, [95] * 6), "provenance": PROV},
     ["stage 'planning'", "results are recorded only after freeze"]),
    ("results without full provenance", "operator", "card_record_results",
     {"card_id": "frozen", "result": seed_result(0, [95] * 6), "provenance": {"job_id": "job-1"}},
     ["provenance.checkpoint_hash", "provenance.eval_config_hash", "required but missing"]),
    ("analysis round 3 before 1", "mechanism-analyzer", "card_write_analysis",
     {"card_id": "evaluated", "round": {"round": 3, "question": "q", "probes": ["failure modes"], "findings": [
         {"statement": "fewer collisions", "evidence": "35% -> 30%"}], "interpretation": "history smooths turning"}},
     ["analysis round 3", "out of order", "the next is round 1"]),
    ("unknown card (write)", "experiment-starter", "card_write_planning",
     {"card_id": "iql-b99", "motivation": {"text": "m"}}, ["no card 'iql-b99'"]),
    ("unknown card (read)", "websearcher", "card_get", {"card_id": "iql-b99"}, ["no card 'iql-b99'"]),
    ("unknown stream", "experiment-starter", "card_create", {"spec": {"stream": "nope", "batch": 1, "title": "t"}},
     ["no stream 'nope'", "known streams: ['iql']"]),
    ("clause with an unknown metric", "experiment-starter", "card_write_planning",
     {"card_id": "planning", "expectation": {"prediction": "p", "clause": CLAUSE | {"metric": "sharpe"}}},
     ["expectation.clause.metric", "'composite', 'success_at_density', 'retention_ratio' or 'custom'", "sharpe"]),
    ("clause threshold not a number", "experiment-starter", "card_write_planning",
     {"card_id": "planning", "expectation": {"prediction": "p", "clause": CLAUSE | {"threshold": "high"}}},
     ["expectation.clause.threshold", "valid number"]),
    ("1 MB of text in a planning part", "experiment-starter", "card_write_planning",
     {"card_id": "planning", "motivation": {"text": MEGABYTE}},
     ["motivation.text", "1048576 bytes", "over the limit of 65536 bytes (64 KiB) per field"]),
    ("1 MB of text in a note", "experiment-builder", "card_add_build_note", {"card_id": "frozen", "text": MEGABYTE},
     ["1048576 bytes", "over the limit of 65536 bytes (64 KiB) per field"]),
    ("control character in a part", "experiment-starter", "card_write_planning",
     {"card_id": "planning", "motivation": {"text": "bell\x07"}}, ["control character '\\x07' at index 4"]),
    ("control character in a note", "experiment-builder", "card_add_build_note",
     {"card_id": "frozen", "text": "nul\x00here"}, ["control character '\\x00' at index 3"]),
    ("path characters in an id (read)", "websearcher", "card_get", {"card_id": "../x"},
     ["card_id", "id '../x' is not allowed", "no '/'"]),
    ("path characters in an id (write)", "experiment-starter", "card_write_planning",
     {"card_id": "../x", "motivation": {"text": "m"}}, ["id '../x' is not allowed"]),
    ("path characters in a new card's id", "experiment-starter", "card_create",
     {"spec": {"stream": "iql", "batch": 9, "title": "t", "card_id": "../x"}}, ["spec.card_id", "id '../x' is not allowed"]),
]


async def three_cards(L):
    """A stream with one card in each of planning, frozen and evaluated (one seed of three); their ids."""
    await L.ok("operator", "stream_create", spec={"name": "iql", "paradigm": "IQL", "anchor": {"profile": ANCHOR}})
    ids = {}
    for stage, batch in (("planning", 1), ("frozen", 2), ("evaluated", 3)):
        card = await L.ok("experiment-starter", "card_create", spec={"stream": "iql", "batch": batch, "title": stage})
        ids[stage] = card["card_id"]
        await L.ok("experiment-starter", "card_write_planning", card_id=ids[stage], **PLAN)
        if stage != "planning":
            await L.ok("operator", "card_freeze", card_id=ids[stage])
    await L.ok("operator", "card_record_results", card_id=ids["evaluated"],
               result=seed_result(0, [95, 85, 75, 65, 55, 45]), provenance=PROV)
    return ids


async def snapshot(reader, ids):
    """card_get and card_events of each card, through one open client."""
    out = {}
    for cid in ids.values():
        out[cid] = [(await reader.call_tool(tool, {"card_id": cid})).structured_content
                    for tool in ("card_get", "card_events")]
    return out


@pytest.mark.parametrize("era", ERAS)
async def test_bad_input_is_refused_naming_the_rule_and_leaves_cards_unchanged(lab, era):
    L = Lab(lab, era)
    ids = await three_cards(L)
    async with L.client("websearcher") as reader:
        before = await snapshot(reader, ids)
        assert [len(events["result"]) for _, events in before.values()] == [4, 5, 6]  # created, 3 parts, frozen, a seed
        for case, role, tool, arguments, needles in BAD_INPUT:
            if arguments.get("card_id") in ids:
                arguments = arguments | {"card_id": ids[arguments["card_id"]]}
            result = await L.call(role, tool, **arguments)
            text = result.content[0].text
            assert result.is_error, case
            for needle in needles:
                assert needle in text, (case, needle, text[:400])
            assert await snapshot(reader, ids) == before, case


needs_sqlite3 = pytest.mark.skipif(shutil.which("sqlite3") is None, reason="needs the sqlite3 shell")


async def evaluated_card(L):
    """ppo-b1 over MCP: planned with `planning()`, frozen, three seeds recorded (events 1-8; 5-8 anchored)."""
    await L.ok("operator", "stream_create", spec={"name": "ppo", "paradigm": "PPO", "anchor": {"profile": ANCHOR}})
    cid = (await L.ok("experiment-starter", "card_create", spec={"stream": "ppo", "batch": 1, "title": "entropy"}))["card_id"]
    await L.ok("experiment-starter", "card_write_planning", card_id=cid, **planning())
    await L.ok("operator", "card_freeze", card_id=cid)
    for seed in (0, 1, 2):
        await L.ok("operator", "card_record_results", card_id=cid, result=seed_result(seed, [91, 82, 71, 62, 52, 42]),
                   provenance=PROV)
    assert (await L.ok("code-reviewer", "card_verify"))["ok"]
    return cid


@needs_sqlite3
@pytest.mark.parametrize("era", ERAS)
async def test_card_verify_reports_a_shell_edit(lab, era):
    L = Lab(lab, era)
    cid = await evaluated_card(L)
    out = shell(lab / DB, "DROP TRIGGER events_no_update; " + PREDICTION_EDIT)
    assert out.returncode == 0, out.stderr
    card = await L.ok("websearcher", "card_get", card_id=cid)
    assert "at most 1 point" in card["expectation"]["prediction"]  # the edit took ...
    report = await L.ok("code-reviewer", "card_verify")  # ... and verify names it
    assert not report["ok"]
    assert report["first_broken"] == {"ppo-b1": 4}  # event 4: the expectation part
    assert {(p["subject"], p["problem"], p["event_n"]) for p in report["problems"]} == {
        ("(database)", "missing_trigger", None), ("ppo-b1", "hash_mismatch", 4),
        ("ppo-b1", "planning_hash_mismatch", 5)}  # the frozen hash no longer fits the edited parts
    one = await L.ok("code-reviewer", "card_verify", card_id=cid)
    assert one["first_broken"] == {"ppo-b1": 4}


@pytest.mark.parametrize("era", ERAS)
async def test_card_verify_catches_a_forger_by_the_anchor_file(lab, era):
    L = Lab(lab, era)
    cid = await evaluated_card(L)
    assert (lab / ANCHORS).exists()
    subprocess.run([sys.executable, "-c", FORGER, str(lab / DB)], check=True, cwd=".")
    card = await L.ok("websearcher", "card_get", card_id=cid)
    assert card["expectation"]["prediction"] == "Composite changes by at most 1 point."
    report = await L.ok("code-reviewer", "card_verify", card_id=cid)
    assert not report["ok"] and report["anchors_checked"] == 8  # one per event of the card
    # Every hash inside cards.db is consistent; the rewritten expectation (4), the freeze and the three
    # results no longer match their anchors.
    assert [(p["problem"], p["event_n"]) for p in report["problems"]] == [("anchor_mismatch", n) for n in range(4, 9)]
    assert report["first_broken"] == {"ppo-b1": 4}


async def test_card_resource_is_markdown(lab):
    L = Lab(lab, "auto")
    await L.ok("operator", "stream_create", spec={"name": "ppo", "paradigm": "PPO"})
    card = await L.ok("experiment-starter", "card_create", spec={"stream": "ppo", "batch": 1, "title": "entropy"})
    server = build_server("cardstore", ServerConfig.create(lab=lab, role="websearcher"))
    async with Client(server.mcp) as client:
        text = (await client.read_resource(f"cards://{card['card_id']}")).contents[0].text
        stream = (await client.read_resource("cards://stream/ppo")).contents[0].text
    assert "entropy" in text and "ppo" in stream

"""cardstore over MCP in-process: a card's whole lifecycle across the roles, in both eras."""

from __future__ import annotations

import pytest
from mcp import Client

from servers.app import ServerConfig
from servers.cli import build_server
from tests.servers.support import ERAS

pytestmark = pytest.mark.anyio

DENS = (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)
ANCHOR = {str(d): s for d, s in zip(DENS, (90, 80, 70, 60, 50, 40))}  # composite 530/9 = 58.89
PROV = {"job_id": "job-1", "checkpoint_hash": "ab" * 16, "eval_config_hash": "cd" * 16}


def seed_result(seed, success):
    return {"seed": seed, "densities": [{"density": d, "episodes": 100, "success": s, "collision": 100 - s}
                                        for d, s in zip(DENS, success)]}


class Lab:
    """One MCP client per role, all on the same lab."""

    def __init__(self, path, era):
        self.path, self.era = path, era

    async def call(self, role, tool, **arguments):
        server = build_server("cardstore", ServerConfig.create(lab=self.path, role=role))
        async with Client(server.mcp, mode=self.era) as client:
            return await client.call_tool(tool, arguments)

    async def ok(self, role, tool, **arguments):
        result = await self.call(role, tool, **arguments)
        assert not result.is_error, result.content[0].text
        return result.structured_content


@pytest.mark.parametrize("era", ERAS)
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


async def test_card_resource_is_markdown(lab):
    L = Lab(lab, "auto")
    await L.ok("operator", "stream_create", spec={"name": "ppo", "paradigm": "PPO"})
    card = await L.ok("experiment-starter", "card_create", spec={"stream": "ppo", "batch": 1, "title": "entropy"})
    server = build_server("cardstore", ServerConfig.create(lab=lab, role="websearcher"))
    async with Client(server.mcp) as client:
        text = (await client.read_resource(f"cards://{card['card_id']}")).contents[0].text
        stream = (await client.read_resource("cards://stream/ppo")).contents[0].text
    assert "entropy" in text and "ppo" in stream

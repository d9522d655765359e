"""kkanbu_curious over MCP in-process: questions sampled from the client's LLM in both eras, gated
by the gatekeeper, and the grounded template when the client offers no sampling."""

from __future__ import annotations

import json

import pytest
from mcp import Client

from tests.servers.support import ERAS
from tests.servers.test_kkanbu_server import load_example, sampler, server

pytestmark = pytest.mark.anyio


@pytest.mark.parametrize("era", ERAS)
async def test_curious_samples_the_clients_llm_and_gates_it(lab, era):
    await load_example(lab)
    seen: list = []
    taste = json.dumps({"question": "Why do you trust coverage of near-collision states over more demos?"})
    async with Client(server(lab).mcp, mode=era, sampling_callback=sampler(taste, seen)) as c:
        t0 = (await c.call_tool("kkanbu_curious", {})).structured_content
    assert t0["generator"] == "mcp_sampling" and t0["question"].startswith("Why do you trust coverage")
    assert len(seen) == 1 and "value depth" in seen[0].system_prompt
    factual = json.dumps({"question": "What batch size do you usually use?"})
    async with Client(server(lab).mcp, mode=era, sampling_callback=sampler(factual, [])) as c:
        t1 = (await c.call_tool("kkanbu_curious", {"session_id": t0["session_id"], "reply":
                                                   "I trust a result only when it survives a new density."}
                                 )).structured_content
    assert t1["depth"] == "identity" and t1["generator"] == "deterministic"
    assert "operational" in t1["rejected_questions"][0]["reason"]


async def test_curious_without_sampling_asks_a_grounded_template(lab):
    await load_example(lab)
    async with Client(server(lab).mcp) as c:
        t0 = (await c.call_tool("kkanbu_curious", {})).structured_content
    assert t0["generator"] == "deterministic" and all(f"[{n}]" in t0["question"] for n in t0["gap"]["node_ids"])

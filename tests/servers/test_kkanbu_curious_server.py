"""kkanbu_curious over MCP in-process: questions sampled from the client's LLM in both eras, gated
by the gatekeeper, and the grounded template when the client offers no sampling; kkanbu_ingest's
extraction sampled the same way."""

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


@pytest.mark.parametrize("era", ERAS)
async def test_ingest_samples_the_clients_llm_for_the_extraction(lab, era):
    await load_example(lab)
    doc = "Review notes. I believe a gain should survive a new density, because one forest can flatter a policy."
    extracted = {"content": "I distrust a gain that only one forest shows", "why": "a forest can flatter a policy",
                 "node_type": "value", "confidence": 0.7}
    seen: list = []
    async with Client(server(lab).mcp, mode=era,
                      sampling_callback=sampler(json.dumps({"nodes": [extracted], "edges": []}), seen)) as c:
        sampled = (await c.call_tool("kkanbu_ingest", {"document": doc, "title": "review"})).structured_content
        # a document without a stance cue is not worth the client's tokens: nothing is sampled
        plain = (await c.call_tool("kkanbu_ingest", {"document": "The forest holds 36 trees in a 20 m square."})
                 ).structured_content
    assert sampled["generator"] == "mcp_sampling"
    assert [(n["content"], n["status"]) for n in sampled["nodes"]] == [(extracted["content"], "pending")]
    assert len(seen) == 1 and "Extract from the document" in seen[0].system_prompt
    assert doc in seen[0].messages[0].content.text
    assert plain["nodes"] == [] and len(seen) == 1
    async with Client(server(lab).mcp, mode=era) as c:  # no sampling: the stance-cue extraction
        fallback = (await c.call_tool("kkanbu_ingest", {"document": doc.replace("gain", "result")})).structured_content
    assert fallback["generator"] == "deterministic" and "survive a new density" in fallback["nodes"][0]["content"]

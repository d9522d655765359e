"""kkanbu over MCP in-process: sampling in both eras, the fallback chain, frozen snapshots, roles."""

from __future__ import annotations

import json

import mcp_types as types
import pytest
from mcp import Client

from servers.app import ServerConfig
from servers.cli import build_server
from tests.servers.support import ERAS

pytestmark = pytest.mark.anyio


def server(lab, role="operator", arm=None, frozen=None):
    options = {"frozen": frozen} if frozen else {}
    return build_server("kkanbu", ServerConfig.create(lab=lab, role=role, arm=arm, options=options))


def sampler(reply: str, seen: list):
    async def callback(ctx, params: types.CreateMessageRequestParams) -> types.CreateMessageResult:
        seen.append(params)
        return types.CreateMessageResult(role="assistant", model="test-llm",
                                         content=types.TextContent(type="text", text=reply))
    return callback


async def load_example(lab):
    async with Client(server(lab).mcp) as client:
        result = await client.call_tool("kkanbu_load_example", {})
        assert not result.is_error, result.content[0].text


QUESTION = "Should we tune the learning rate to beat the anchor, or probe why the policy fails in dense forest?"


@pytest.mark.parametrize("era", ERAS)
async def test_answer_samples_the_clients_llm(lab, era):
    await load_example(lab)
    seen = []
    reply = json.dumps({"answer": "Probe the failure first; tuning hides the mechanism.", "llm_confidence": 0.9,
                        "uncertainty_reasoning": "the stances are direct"})
    async with Client(server(lab, "mechanism-analyzer").mcp, mode=era, sampling_callback=sampler(reply, seen)) as c:
        result = await c.call_tool("kkanbu_answer", {"question": QUESTION, "stream": "pil-control"})
    assert not result.is_error, result.content[0].text
    answer = result.structured_content
    assert answer["generator"] == "mcp_sampling" and answer["answer"].startswith("Probe the failure first")
    assert answer["confidence"] == min(answer["graph_confidence"], 0.9)
    assert answer["node_ids"]  # grounded in retrieved stances
    [params] = seen
    # The sampled prompt carries the retrieved stances (identity-first context) and the question.
    assert params.system_prompt and QUESTION in json.dumps([m.content.text for m in params.messages])
    async with Client(server(lab).mcp) as c:
        ledger = (await c.call_tool("kkanbu_ledger", {})).structured_content["result"]
    assert ledger[0]["role"] == "mechanism-analyzer" and ledger[0]["question"] == QUESTION


@pytest.mark.parametrize("era", ERAS)
async def test_without_sampling_the_grounded_answerer_speaks(lab, era):
    await load_example(lab)
    async with Client(server(lab, "brainstormer").mcp, mode=era) as c:
        answer = (await c.call_tool("kkanbu_answer", {"question": QUESTION})).structured_content
    assert answer["generator"] == "deterministic"
    assert any("sampling" in a["error"] for a in answer["attempts"] if a.get("error"))


AXES = ["learning-rate sweep", "training density: a single density evaluated on a density sweep",
        "quantum gravity near black holes"]


@pytest.mark.parametrize("era", ERAS)
async def test_answer_ranks_options_without_an_llm(lab, era):
    await load_example(lab)
    async with Client(server(lab, "brainstormer").mcp, mode=era) as c:
        result = await c.call_tool("kkanbu_answer", {"question": "Which axis should the batch test?",
                                                     "options": AXES})
    assert not result.is_error, result.content[0].text
    answer = result.structured_content
    ranked = answer["ranked_options"]
    assert [o["option"] for o in ranked] == [AXES[1], AXES[2], AXES[0]]
    assert ranked[1]["abstained"] and ranked[2]["score"] < 0 and "o-tuned-fragile" in ranked[2]["opposing_ids"]
    assert answer["generator"] == "deterministic" and AXES[1] in answer["answer"]


@pytest.mark.parametrize("era", ERAS)
async def test_a_sampled_ranking_is_fused_with_the_graphs(lab, era):
    await load_example(lab)
    seen = []
    reply = json.dumps({"answer": "Density first.", "llm_confidence": 0.8, "uncertainty_reasoning": "",
                        "ranking": [AXES[1], AXES[0]]})
    async with Client(server(lab, "brainstormer").mcp, mode=era, sampling_callback=sampler(reply, seen)) as c:
        answer = (await c.call_tool("kkanbu_answer", {"question": "Which axis?",
                                                      "options": AXES[:2]})).structured_content
    assert answer["generator"] == "mcp_sampling"  # the digest covered the options, so the reply was taken
    assert "# Options to rank" in seen[0].messages[-1].content.text
    top, last = answer["ranked_options"]
    assert top["option"] == AXES[1] and top["llm_score"] == 1.0 and last["llm_score"] == -1.0


async def test_too_many_options_is_a_clear_error(lab):
    await load_example(lab)
    async with Client(server(lab).mcp) as c:
        result = await c.call_tool("kkanbu_answer", {"question": "Which?", "options": [f"o{i}" for i in range(21)]})
    assert result.is_error and "20" in result.content[0].text


@pytest.mark.parametrize("era", ERAS)
async def test_a_sampling_reply_that_is_not_json_falls_back_and_is_recorded(lab, era):
    await load_example(lab)
    async with Client(server(lab, "websearcher").mcp, mode=era,
                      sampling_callback=sampler("Sure! I think you should tune it.", [])) as c:
        answer = (await c.call_tool("kkanbu_answer", {"question": QUESTION})).structured_content
    assert answer["generator"] == "deterministic"
    failed = [a for a in answer["attempts"] if a["generator"] == "mcp_sampling"]
    assert failed and failed[0]["error"]


async def test_frozen_server_answers_and_refuses_learning(lab):
    await load_example(lab)
    async with Client(server(lab).mcp) as c:
        snapshot = (await c.call_tool("kkanbu_freeze", {"name": "run-1"})).structured_content
        before = (await c.call_tool("kkanbu_export", {})).structured_content
    async with Client(server(lab, frozen=snapshot["hash"][:12]).mcp) as c:
        answer = (await c.call_tool("kkanbu_answer", {"question": QUESTION})).structured_content
        refused = await c.call_tool("kkanbu_learn", {"content": "Scores are all that matter.", "why": "x"})
    assert answer["snapshot_hash"] == snapshot["hash"]
    assert refused.is_error and "frozen snapshot" in refused.content[0].text and "learning is disabled" in \
        refused.content[0].text
    async with Client(server(lab).mcp) as c:
        after = (await c.call_tool("kkanbu_export", {})).structured_content
    assert after == before


@pytest.mark.parametrize("era", ERAS)
async def test_roles_and_arms_gate_kkanbu(lab, era):
    async with Client(server(lab, "experiment-builder").mcp, mode=era) as c:
        assert (await c.list_tools()).tools == []
        refused = await c.call_tool("kkanbu_answer", {"question": QUESTION})
    assert refused.is_error and "'experiment-builder'" in refused.content[0].text
    async with Client(server(lab, "mechanism-analyzer", arm="without-kkanbu").mcp, mode=era) as c:
        refused = await c.call_tool("kkanbu_answer", {"question": QUESTION})
    assert refused.is_error and "arm 'without-kkanbu'" in refused.content[0].text


async def test_bad_input_is_a_clear_error_and_changes_nothing(lab):
    await load_example(lab)
    async with Client(server(lab).mcp) as c:
        before = (await c.call_tool("kkanbu_export", {})).structured_content
        cases = [
            ("kkanbu_learn", {"content": "x", "confidence": 1.5}, "confidence"),
            ("kkanbu_learn", {"content": "x", "node_type": "vibe"}, "vibe"),
            ("kkanbu_answer", {"question": "q" * 100_000}, "question"),
            ("kkanbu_answer", {"question": "why?", "session_id": "s-nope"}, "s-nope"),
            ("kkanbu_correct", {"node_id": "n-nope", "content": "y"}, "n-nope"),
            ("kkanbu_of_who", {"name": "nobody", "create": False}, "nobody"),
        ]
        for tool, args, fragment in cases:
            result = await c.call_tool(tool, args)
            assert result.is_error and fragment in result.content[0].text, (tool, result.content[0].text)
        after = (await c.call_tool("kkanbu_export", {})).structured_content
    assert after == before


@pytest.mark.slow
async def test_cli_loads_freezes_and_serves_a_frozen_snapshot_over_stdio(lab):
    import sys

    from mcp import StdioServerParameters

    from tests.servers.support import ROOT, nodrift_cli

    loaded = nodrift_cli("kkanbu", "load-example", "--lab", str(lab))
    assert loaded.returncode == 0 and "50 nodes" in loaded.stdout, loaded.stderr
    frozen = nodrift_cli("kkanbu", "freeze", "example", "--lab", str(lab))
    snapshot = frozen.stdout.split()[0]
    again = nodrift_cli("kkanbu", "load-example", "--lab", str(lab))
    assert again.returncode == 2 and "example" in again.stderr  # already there: a clear error, nothing lost
    params = StdioServerParameters(command=sys.executable, cwd=str(ROOT), args=[
        "-m", "servers.cli", "serve", "kkanbu", "--role", "operator", "--lab", str(lab), "--frozen", snapshot])
    async with Client(params) as c:
        answer = (await c.call_tool("kkanbu_answer", {"question": QUESTION})).structured_content
        refused = await c.call_tool("kkanbu_curious", {})
    assert answer["snapshot_hash"] == snapshot
    assert refused.is_error and "learning is disabled" in refused.content[0].text

"""kkanbu selections: over HTTP each bearer token has its own selected profile; in-process, the process."""

from __future__ import annotations

import json
import subprocess
import sys

import httpx2
import mcp_types as types
import pytest
from mcp import Client
from mcp.client.streamable_http import streamable_http_client

from servers.app import ServerConfig
from servers.cli import build_server
from servers.tokens import TokenStore
from tests.servers.support import ERAS, ROOT, free_port, wait_for_port

pytestmark = pytest.mark.anyio

QUESTION = "Should we tune the learning rate to beat the anchor, or probe why the policy fails in dense forest?"


def kkanbu_http(lab, *extra: str):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "servers.cli", "serve", "kkanbu", "--lab", str(lab), "--transport", "http",
         "--port", str(port), *extra],
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    wait_for_port(port, proc)
    return proc, f"http://127.0.0.1:{port}/mcp"


@pytest.fixture
def serve(lab):
    procs = []

    def start(*extra: str) -> str:
        proc, url = kkanbu_http(lab, *extra)
        procs.append(proc)
        return url

    yield start
    for proc in procs:
        proc.terminate()
        proc.wait(timeout=10)


def token(lab) -> str:
    """An operator token, minted in-process into the lab's auth.db as `nodrift token create` does."""
    config = ServerConfig.create(lab=lab)
    secret, _ = TokenStore(config.lab.auth_db).create("operator", config.manifest.default_arm)
    return secret


def client(url, bearer, era, sampling_callback=None):
    headers = {"Authorization": f"Bearer {bearer}"}
    return Client(streamable_http_client(url, http_client=httpx2.AsyncClient(headers=headers)), mode=era,
                  sampling_callback=sampling_callback)


def sampler(seen: list):
    reply = json.dumps({"answer": "Probe first.", "llm_confidence": 0.9, "uncertainty_reasoning": "direct"})

    async def callback(ctx, params: types.CreateMessageRequestParams) -> types.CreateMessageResult:
        seen.append(params)
        return types.CreateMessageResult(role="assistant", model="test-llm",
                                         content=types.TextContent(type="text", text=reply))
    return callback


async def ok(c, tool, args=None):
    result = await c.call_tool(tool, args or {})
    assert not result.is_error, (tool, result.content[0].text)
    return result.structured_content


@pytest.mark.parametrize("era", ERAS)
async def test_two_tokens_select_two_profiles_and_each_answers_from_its_own(lab, serve, era):
    url = serve()
    alice, bob = token(lab), token(lab)
    seen: list = []
    async with client(url, alice, era, sampler(seen)) as a, client(url, bob, era) as b:
        await ok(a, "kkanbu_of_who", {"name": "alice"})
        await ok(b, "kkanbu_of_who", {"name": "bob"})  # after alice's selection: it must not replace hers
        await ok(a, "kkanbu_learn", {"content": "Probe failures before tuning.", "why": "mechanism first"})
        await ok(b, "kkanbu_learn", {"content": "Beat the anchor first.", "why": "scores first"})
        await ok(b, "kkanbu_learn", {"content": "Report wins only.", "why": "momentum"})
        answer_a = await ok(a, "kkanbu_answer", {"question": QUESTION})
        answer_b = await ok(b, "kkanbu_answer", {"question": QUESTION})
        status_a, status_b = await ok(a, "kkanbu_status"), await ok(b, "kkanbu_status")
        export_a = (await ok(a, "kkanbu_export"))["data"]
    assert (answer_a["profile"], answer_b["profile"]) == ("alice", "bob")
    assert "Probe failures before tuning." in str(export_a) and "Beat the anchor first." not in str(export_a)
    assert status_a != status_b
    # Alice's client samples: the prompt, built before the tool body runs, holds her stances, not Bob's.
    assert answer_a["generator"] == "mcp_sampling" and answer_b["generator"] != "mcp_sampling"
    prompt = json.dumps([seen[0].system_prompt, *[m.content.text for m in seen[0].messages]])
    assert "Probe failures before tuning." in prompt and "Beat the anchor first." not in prompt
    # A new connection with the same token keeps its selection (the token is the caller, not the connection).
    async with client(url, alice, era) as again:
        assert (await ok(again, "kkanbu_answer", {"question": QUESTION}))["profile"] == "alice"


async def test_a_frozen_http_server_refuses_learning_for_every_token(lab, serve):
    async with Client(build_server("kkanbu", ServerConfig.create(lab=lab, role="operator")).mcp) as c:
        await ok(c, "kkanbu_load_example")
        snapshot = (await ok(c, "kkanbu_freeze"))["hash"]
    url = serve("--frozen", snapshot)
    async with client(url, token(lab), "auto") as a, client(url, token(lab), "legacy") as b:
        for c in (a, b):
            assert (await ok(c, "kkanbu_answer", {"question": QUESTION}))["snapshot_hash"] == snapshot
            refused = await c.call_tool("kkanbu_learn", {"content": "Scores are all that matter.", "why": "x"})
            assert refused.is_error and "learning is disabled" in refused.content[0].text
            other = await c.call_tool("kkanbu_of_who", {"name": "someone-else"})
            assert other.is_error and "frozen snapshot" in other.content[0].text


@pytest.mark.parametrize("era", ERAS)
async def test_in_process_the_process_is_the_one_caller(lab, era):
    server = build_server("kkanbu", ServerConfig.create(lab=lab, role="operator"))
    async with Client(server.mcp, mode=era) as c:
        await ok(c, "kkanbu_of_who", {"name": "alice"})
        await ok(c, "kkanbu_of_who", {"name": "bob"})
    async with Client(server.mcp, mode=era) as c:  # a later client of the same process keeps the selection
        assert (await ok(c, "kkanbu_answer", {"question": QUESTION}))["profile"] == "bob"

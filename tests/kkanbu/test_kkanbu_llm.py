"""The generator chain: sampling callables (sync / async), presampled replies, the OpenAI-compatible
endpoint against a real HTTP server on 127.0.0.1, defensive parsing and recorded fallbacks."""

import http.server
import json
import threading
import time

import anyio
import pytest

from kkanbu import CallableGenerator, OpenAICompatGenerator, PresampledGenerator
from kkanbu.errors import ConfigurationError, GenerationError
from kkanbu.llm import extract_json

GOOD = json.dumps({"answer": "I would not tune it; spend the seeds on a new idea.",
                   "llm_confidence": 0.8, "uncertainty_reasoning": "none"})
Q = "Should we sweep the learning rate before the next card?"


class ChatHandler(http.server.BaseHTTPRequestHandler):
    replies: list = []
    seen: list = []

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        ChatHandler.seen.append((self.path, self.headers.get("Authorization"), body))
        kind, payload = ChatHandler.replies.pop(0) if ChatHandler.replies else ("ok", GOOD)
        if kind == "sleep":
            time.sleep(payload)
            payload = GOOD
        if kind == "http":
            self.send_response(payload)
            self.end_headers()
            return
        data = (json.dumps({"model": "tiny", "choices": [{"message": {"role": "assistant",
                                                                       "content": payload}}]})
                if kind in ("ok", "sleep") else payload).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        try:
            self.wfile.write(data)
        except BrokenPipeError:  # the client timed out first
            pass

    def log_message(self, *args):
        pass


@pytest.fixture
def server():
    ChatHandler.replies, ChatHandler.seen = [], []
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), ChatHandler)
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/v1"
    srv.shutdown()
    srv.server_close()


def test_openai_compatible_endpoint_from_env(example, server, monkeypatch):
    monkeypatch.setenv("KKANBU_LLM_URL", server)
    monkeypatch.setenv("KKANBU_LLM_MODEL", "tiny")
    monkeypatch.setenv("KKANBU_LLM_API_KEY", "sekret")
    r = example.answer(Q, role="brainstormer")
    assert r.generator == "openai_compat" and r.llm_confidence == 0.8
    assert r.answer.startswith("I would not tune it")
    path, auth, body = ChatHandler.seen[0]
    assert path == "/v1/chat/completions" and auth == "Bearer sekret"
    assert body["model"] == "tiny" and body["messages"][0]["role"] == "system"
    assert "## Direct matches" in body["messages"][-1]["content"]
    assert r.confidence == min(r.graph_confidence, 0.8)


@pytest.mark.parametrize("reply, reason", [
    (("ok", "this is not json at all"), "malformed JSON"),
    (("ok", json.dumps({"answer": "x", "llm_confidence": 1.5})), "outside [0, 1]"),
    (("ok", json.dumps({"answer": "I'm sorry, I can't help with that.", "llm_confidence": 0.9})),
     "refusal"),
    (("ok", "I cannot help with this request."), "refusal"),
    (("ok", json.dumps({"llm_confidence": 0.5})), "answer is missing"),
    (("raw", "{not json"), "not JSON"),
    (("raw", json.dumps({"choices": []})), "no choices"),
    (("http", 500), "HTTP 500"),
])
def test_bad_endpoint_replies_fall_back_to_deterministic(example, server, reply, reason, state_of):
    ChatHandler.replies = [reply]
    gen = OpenAICompatGenerator(server, "tiny", timeout_s=5)
    before = state_of(example)
    r = example.answer(Q, llm=gen)
    assert r.generator == "deterministic"
    assert [a.generator for a in r.attempts] == ["openai_compat", "deterministic"]
    assert not r.attempts[0].ok and reason in r.attempts[0].error
    assert state_of(example) == before  # the graph is unchanged; only the ledger grew
    assert example.ledger()[-1].generator == "deterministic"


def test_endpoint_timeout_falls_back(example, server):
    ChatHandler.replies = [("sleep", 1.5)]
    r = example.answer(Q, llm=OpenAICompatGenerator(server, "tiny", timeout_s=0.3))
    assert r.generator == "deterministic" and "timeout" in r.attempts[0].error


def test_unreachable_endpoint_and_bad_config():
    with pytest.raises(ConfigurationError, match="ftp://x"):
        OpenAICompatGenerator("ftp://x", "m")
    with pytest.raises(ConfigurationError, match="KKANBU_LLM_MODEL"):
        OpenAICompatGenerator.from_env({"KKANBU_LLM_URL": "http://127.0.0.1:9"})
    assert OpenAICompatGenerator.from_env({}) is None


def test_misconfigured_env_is_a_recorded_fallback(example, monkeypatch):
    monkeypatch.setenv("KKANBU_LLM_URL", "http://127.0.0.1:9/v1")
    monkeypatch.delenv("KKANBU_LLM_MODEL", raising=False)
    r = example.answer(Q)
    assert r.generator == "deterministic" and "KKANBU_LLM_MODEL" in r.attempts[0].error


def test_chain_order_sampling_then_endpoint_then_deterministic(example, server):
    calls = []

    def complete(system, messages, max_tokens):
        calls.append((system, messages, max_tokens))
        return "sorry, not json"

    r = example.answer(Q, llm=[complete, OpenAICompatGenerator(server, "tiny")])
    assert [a.generator for a in r.attempts] == ["mcp_sampling", "openai_compat"]
    assert r.generator == "openai_compat"
    system, messages, max_tokens = calls[0]
    assert "kkanbu" in system and messages[-1]["role"] == "user" and max_tokens == 700


def test_sync_sampling_callable_and_timeout(example):
    r = example.answer(Q, llm=lambda s, m, k: GOOD)
    assert r.generator == "mcp_sampling" and r.llm_confidence == 0.8

    def slow(s, m, k):
        time.sleep(1.0)
        return GOOD

    r = example.answer(Q, llm=CallableGenerator(slow, timeout_s=0.2))
    assert r.generator == "deterministic" and "timeout" in r.attempts[0].error


def test_async_sampling_callable(example):
    async def complete(system, messages, max_tokens):
        await anyio.sleep(0)
        return "```json\n" + GOOD + "\n```"

    r = example.answer(Q, llm=complete)  # sync call, async callable: run in its own loop
    assert r.generator == "mcp_sampling"

    async def main():
        return await example.answer_async(Q, llm=complete)

    r2 = anyio.run(main)
    assert r2.generator == "mcp_sampling" and r2.answer == r.answer

    async def sync_in_loop():
        return example.answer(Q, llm=complete)  # wrong variant: recorded, falls back

    r3 = anyio.run(sync_in_loop)
    assert r3.generator == "deterministic" and "answer_async" in r3.attempts[0].error


def test_presampled_reply_with_digest(example):
    req = example.answer_request(Q)
    r = example.answer(Q, llm=PresampledGenerator(GOOD, request_digest=req.digest()))
    assert r.generator == "mcp_sampling"
    example.learn("Sweeping the learning rate is tuning, and I distrust it.", node_type="value")
    r = example.answer(Q, llm=PresampledGenerator(GOOD, request_digest=req.digest()))
    assert r.generator == "deterministic" and "stale" in r.attempts[0].error
    r = example.answer(Q, llm=PresampledGenerator(None, reason_if_missing="client has no sampling"))
    assert r.attempts[0].error == "client has no sampling"
    r = example.answer(Q, llm="not json")  # a raw reply string is a presampled reply
    assert r.generator == "deterministic" and "malformed JSON" in r.attempts[0].error


def test_extract_json_tolerates_prose_and_fences():
    assert extract_json('Sure! {"a": 1} trailing') == {"a": 1}
    assert extract_json('```json\n{"a": {"b": 2}}\n```') == {"a": {"b": 2}}
    with pytest.raises(GenerationError, match="empty"):
        extract_json("  ")


def test_generator_exception_is_recorded(example):
    def boom(s, m, k):
        raise RuntimeError("transport closed")

    r = example.answer(Q, llm=boom)
    assert r.generator == "deterministic" and "transport closed" in r.attempts[0].error

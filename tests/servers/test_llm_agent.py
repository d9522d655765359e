"""An LLM-driven role through real MCP servers (stdio subprocesses), its model a wire-protocol stand-in."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from contextlib import AsyncExitStack
from dataclasses import replace

import pytest

from cards.lab_store import open_lab_store
from servers.audit import read_lab_audit
from servers.agents.providers import ProviderConfig, ProviderError, kkanbu_env, resolve
from servers.agents.tool_loop import AgentStopped, LLMAgent
from servers.loop import Agent, LoopConfig, Record
from servers.roles import load_manifest
from tests.servers.llm_standin import StandIn, Turn, last_tool_results, queue, tool_names
from tests.servers.support import ROOT, free_port, nodrift_cli

pytestmark = pytest.mark.anyio
PROPOSAL = {"stream": "pil-control", "proposal": {"text": "Test network.encoder -> attention: beams matter.",
                                                  "author": "brainstormer (stand-in)"}}


def audit_rows(lab) -> list[dict]:
    """The lab's audit log (what `nodrift audit` prints), in time order."""
    return [r.model_dump() for r in read_lab_audit(sorted(lab.glob("*.db")))]


async def brainstormer(lab, stack: AsyncExitStack, standin: StandIn, provider: str, max_turns: int = 8) -> LLMAgent:
    """A brainstormer on the cardstore server only (its other servers would only slow the test)."""
    cfg = LoopConfig(lab=lab, arm="without-kkanbu")
    open_lab_store(lab).create_stream({"name": "pil-control", "paradigm": "pil-control"})
    base = standin.base_url + ("/v1" if provider == "openai" else "")
    model = ProviderConfig(provider, "stand-in", base_url=base, api_key="test", max_turns=max_turns)
    return LLMAgent(Agent("brainstormer", cfg, stack, Record()), model, load_manifest(), servers=["cardstore"])


@pytest.mark.parametrize("provider", ["anthropic", "openai"])
@pytest.mark.slow
async def test_refused_call_reaches_the_agent_and_every_call_carries_its_role(lab, provider):
    def policy(request: dict) -> Turn:
        results = last_tool_results(request)
        if not results:  # first turn: a tool of another role
            return Turn("Let me open a card myself.", [("card_create", {"spec": {"stream": "pil-control",
                                                                                 "batch": 1, "title": "x"}})])
        if "not in the manifest of role 'brainstormer'" in results[0]:
            return Turn(calls=[("proposal_write", PROPOSAL)])
        return Turn("Proposal stored.")

    lab.mkdir(parents=True, exist_ok=True)
    with StandIn(policy) as standin:
        async with AsyncExitStack() as stack:
            agent = await brainstormer(lab, stack, standin, provider)
            run = await agent.run("Write the next proposal for pil-control.")
    assert run.final == "Proposal stored."
    assert [c["tool"] for c in run.calls] == ["card_create", "proposal_write"]
    assert [c["ok"] for c in run.calls] == [False, True]
    # the agent saw exactly its role's tools, and the refusal as a tool result
    first, second = standin.requests[0], standin.requests[1]
    assert "proposal_write" in tool_names(first) and "card_create" not in tool_names(first)
    assert "not in the manifest of role 'brainstormer'" in last_tool_results(second)[0]
    assert run.usage.requests == 3 and run.usage.input_tokens == 300 and run.usage.output_tokens == 60
    rows = audit_rows(lab)
    assert [(r["role"], r["tool"], r["outcome"]) for r in rows] == [
        ("brainstormer", "card_create", "refused"), ("brainstormer", "proposal_write", "ok")]


async def test_malformed_model_output_gets_clear_errors_and_loses_nothing(lab):
    """Bad JSON arguments and an unknown tool (one session), then an endless loop, then a rejected answer."""

    async def check(text: str) -> str | None:
        return None if text.startswith("{") else "end with one JSON object {\"axis\": ...}"

    lab.mkdir(parents=True, exist_ok=True)
    policy = queue(Turn(calls=[("proposal_write", PROPOSAL)]),
                   Turn(calls=[("proposal_write", '{"stream": "pil-control", "proposal": {'), ("teleport", {})]),
                   Turn("done"))
    with StandIn(lambda request: policy(request)) as standin:
        async with AsyncExitStack() as stack:
            agent = await brainstormer(lab, stack, standin, "openai")
            run = await agent.run("Write the next proposal.")
            bad_json, unknown = last_tool_results(standin.requests[2])
            assert "arguments of proposal_write are not valid JSON" in bad_json and "Send one JSON object" in bad_json
            assert "unknown tool 'teleport'" in unknown and "proposal_write" in unknown
            assert run.final == "done"
            # the good call before the malformed ones is stored; the malformed ones never reached a server
            rows = [r for r in audit_rows(lab) if r["role"] == "brainstormer"]
            assert [(r["tool"], r["outcome"]) for r in rows] == [("proposal_write", "ok")]

            # an endless tool loop: the bound stops it, and every call it made is stored
            policy = queue(Turn(calls=[("card_list", {"stream": "pil-control"})]))
            standin.requests.clear()
            agent.cfg = replace(agent.cfg, max_turns=4)
            with pytest.raises(AgentStopped, match="made 4 model requests without an accepted answer"):
                await agent.run("List the cards.")
            assert len(standin.requests) == 4
            assert [r["tool"] for r in audit_rows(lab) if r["role"] == "brainstormer"][1:] == ["card_list"] * 4

            # a final answer the task rejects goes back to the model with the reason
            policy = queue(Turn("I pick the encoder."), Turn('{"axis": "network.encoder"}'))
            standin.requests.clear()
            run = await agent.run("Pick an axis.", check=check)
    assert run.final == '{"axis": "network.encoder"}'
    assert "Your answer was not accepted: end with one JSON object" in json.dumps(standin.requests[1]["messages"][-1])


@pytest.mark.parametrize("model, limit", [("o3-mini", "max_completion_tokens"), ("gpt-5", "max_completion_tokens"),
                                          ("gpt-4o", "max_tokens"), ("qwen2.5-7b-instruct", "max_tokens")])
async def test_openai_reasoning_models_get_max_completion_tokens(lab, model, limit):
    """The stand-in answers `max_tokens` to a reasoning model with OpenAI's 400, as the API does."""
    lab.mkdir(parents=True, exist_ok=True)
    with StandIn(queue(Turn("Nothing to do."))) as standin:
        async with AsyncExitStack() as stack:
            agent = await brainstormer(lab, stack, standin, "openai")
            agent.cfg = replace(agent.cfg, model=model, max_tokens=321)
            run = await agent.run("Say what you would do.")
    assert run.final == "Nothing to do." and not standin.refused
    [request] = standin.requests
    assert request[limit] == 321
    assert ({"max_tokens", "max_completion_tokens"} - {limit}).isdisjoint(request)


def test_provider_configuration_has_one_place(tmp_path):
    (tmp_path / "llm.toml").write_text(
        '[llm]\nmodel = "openai:qwen"\nbase_url = "http://127.0.0.1:9/v1"\nmax_turns = 5\n'
        '[llm.roles.mechanism-analyzer]\nmodel = "anthropic:claude-x"\n'
        '[llm.kkanbu]\nmodel = "openai:small"\n'
        '[llm.prices."anthropic:claude-x"]\ninput = 3.0\noutput = 15.0\n')
    env = {"OPENAI_API_KEY": "k1", "ANTHROPIC_API_KEY": "k2"}
    default = resolve(tmp_path, "brainstormer", env=env)
    assert (default.spec, default.base_url, default.api_key, default.max_turns) == (
        "openai:qwen", "http://127.0.0.1:9/v1", "k1", 5)
    analyzer = resolve(tmp_path, "mechanism-analyzer", env=env)
    assert analyzer.spec == "anthropic:claude-x" and analyzer.api_key == "k2"
    assert analyzer.cost(1_000_000, 100_000) == 4.5
    assert resolve(tmp_path, "brainstormer", spec="anthropic:claude-y", env=env).spec == "anthropic:claude-y"
    assert resolve(tmp_path, "brainstormer", env={"NODRIFT_LLM_MODEL": "openai:env"}).spec == "openai:env"
    with pytest.raises(ProviderError, match=r"needs an API key in \$ANTHROPIC_API_KEY"):
        resolve(None, spec="anthropic:claude-x", env={})
    # kkanbu's own model, from the same file; an explicit KKANBU_LLM_URL still wins
    assert kkanbu_env(tmp_path, env) == {"KKANBU_LLM_URL": "http://127.0.0.1:9/v1", "KKANBU_LLM_MODEL": "small",
                                         "KKANBU_LLM_API_KEY": "k1"}
    assert kkanbu_env(tmp_path, {"KKANBU_LLM_URL": "http://elsewhere"}) == {}
    with pytest.raises(ProviderError, match="PROVIDER:MODEL"):
        resolve(tmp_path, spec="claude-x")
    with pytest.raises(ProviderError, match="no model configured"):
        resolve(tmp_path / "empty", env={})


async def test_kkanbu_server_answers_with_the_model_the_lab_configures(lab):
    """`[llm.kkanbu]` in the lab's llm.toml is the endpoint `nodrift serve kkanbu` generates with."""
    lab.mkdir(parents=True, exist_ok=True)
    loaded = nodrift_cli("kkanbu", "load-example", "--lab", str(lab))
    assert loaded.returncode == 0, loaded.stderr
    reply = json.dumps({"answer": "Prefer the attention encoder.", "llm_confidence": 0.8,
                        "uncertainty_reasoning": "one stance"})
    with StandIn(queue(Turn(reply))) as standin:
        (lab / "llm.toml").write_text(f'[llm.kkanbu]\nmodel = "openai:kkanbu-small"\nbase_url = "{standin.base_url}/v1"\n')
        async with AsyncExitStack() as stack:
            agent = Agent("brainstormer", LoopConfig(lab=lab, arm="with-kkanbu"), stack, Record())
            answer = await agent.call("kkanbu", "kkanbu_answer", question="Which encoder next for dense forests?")
    assert agent.record.consults == [answer["ledger_id"]]  # the run counts every consult, an LLM agent's too
    assert answer["generator"] == "openai_compat", answer["attempts"]
    assert answer["answer"] == "Prefer the attention encoder."
    assert [r["model"] for r in standin.requests] == ["kkanbu-small"]



@pytest.mark.slow
def test_a_model_that_cannot_be_reached_stops_the_loop_with_its_own_message(lab):
    """The error raised inside the loop, not an ExceptionGroup nested once per open MCP client."""
    from servers.agents.batch_tasks import LLM_ROLES

    store = open_lab_store(lab)
    store.create_stream({"name": "pil-control", "paradigm": "pil-control"})
    store.set_stream_anchor("pil-control", {"profile": {d: 50.0 for d in (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)}})
    closed = free_port()  # nothing listens there
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NODRIFT_LLM_BASE_URL": f"http://127.0.0.1:{closed}",
           "ANTHROPIC_API_KEY": "test"}
    done = subprocess.run([sys.executable, "-m", "servers.cli", "loop", "--agents", "llm", "--model", "anthropic:nobody",
                           "--arm", "without-kkanbu", "--scale", "tiny", "--lab", str(lab)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, env=env, stdin=subprocess.DEVNULL)
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"{LLM_ROLES[0]}: the model request to anthropic:nobody failed" in done.stderr
    assert "ExceptionGroup" not in done.stderr and "Traceback" not in done.stderr

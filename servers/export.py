"""Client configuration: Claude Code agents (one per role) and a Claude Desktop snippet.

Every agent gets its own MCP servers started with ``--role <role>``, so the servers enforce the
manifest even if the client ignored the agent's tool list.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from servers.roles import Manifest

SERVERS = ("cardstore", "kkanbu", "navlab")


def server_entry(server: str, role: str, arm: str, lab: Path, command: str) -> dict:
    return {"command": command, "args": ["-m", "servers.cli", "serve", server, "--role", role, "--arm", arm,
                                         "--lab", str(lab)], "env": {}}


def role_tools(manifest: Manifest, defined: dict[str, set[str]], role: str, arm: str) -> dict[str, list[str]]:
    return {server: sorted(manifest.allowed(role, arm, server, defined.get(server, set()))) for server in SERVERS
            if manifest.allowed(role, arm, server, defined.get(server, set()))}


def agent_markdown(manifest: Manifest, role: str, tools: dict[str, list[str]], arm: str, lab: Path,
                   command: str) -> str:
    names = [f"mcp__{server}__{tool}" for server, ts in tools.items() for tool in ts]
    servers = [{server: server_entry(server, role, arm, lab, command)} for server in tools]
    front = ["---", f"name: {role}", f"description: {json.dumps(manifest.roles[role].purpose)}",
             f"tools: {', '.join(names)}", f"mcpServers: {json.dumps(servers)}", "---", ""]
    charter = (manifest.prompt_dir / manifest.roles[role].prompt).read_text(encoding="utf-8")
    return "\n".join(front) + charter


ORCHESTRATOR = """# nodrift orchestrator

Run one batch of stream {{STREAM}} per request, by delegating to the role agents in this order,
each with only the context it needs; never do a role's work yourself:

1. websearcher — the stream's synthesis note.
2. brainstormer — the next proposal (in the with-kkanbu arm it relays kkanbu verbatim).
3. experiment-starter — card planning parts and the workspace.
4. experiment-builder — the single mutated axis in the workspace.
5. code-reviewer — diff and envelope; approve or reject.
6. maintainer — launch, walk the queue, replicates unless seed 1 cratered.
7. experiment-debugger — only if a job failed: a debug note, then relaunch.
8. experiment-initial-analyzer — the actual result (the verdict is computed).
9. mechanism-analyzer — three probe rounds and the register turn.

The next batch starts from the last card's open question. Every agent's servers enforce its role:
a refusal means the step belongs to another agent. The arm of this export is {{ARM}}.
"""


def export_claude_code(manifest: Manifest, defined: dict[str, set[str]], arm: str, lab: Path, out: Path,
                       command: str = sys.executable) -> list[Path]:
    """Write ``.mcp.json`` (the operator's servers), ``.claude/agents/<role>.md`` and the orchestrator."""
    written = []
    agents = out / ".claude" / "agents"
    agents.mkdir(parents=True, exist_ok=True)
    for role in sorted(manifest.roles):
        if role == "operator":
            continue
        tools = role_tools(manifest, defined, role, arm)
        path = agents / f"{role}.md"
        path.write_text(agent_markdown(manifest, role, tools, arm, lab, command), encoding="utf-8")
        written.append(path)
    mcp = {"mcpServers": {server: server_entry(server, "operator", arm, lab, command) for server in SERVERS}}
    (out / ".mcp.json").write_text(json.dumps(mcp, indent=2) + "\n")
    written.append(out / ".mcp.json")
    orchestrator = out / ".claude" / "nodrift-orchestrator.md"
    orchestrator.write_text(ORCHESTRATOR.replace("{{ARM}}", arm).replace("{{STREAM}}", "<stream>"))
    written.append(orchestrator)
    return written


def claude_desktop_snippet(arm: str, lab: Path, role: str = "operator", command: str = sys.executable) -> str:
    """The ``mcpServers`` block for claude_desktop_config.json (one role; the person is the operator)."""
    return json.dumps({"mcpServers": {f"nodrift-{server}": server_entry(server, role, arm, lab, command)
                                      for server in SERVERS}}, indent=2)

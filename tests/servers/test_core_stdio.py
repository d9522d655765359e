"""The demo server started by the real command line as a subprocess, over stdio."""

from __future__ import annotations

import sys

import pytest
from mcp import Client, StdioServerParameters

from tests.servers.support import DEMO_MANIFEST, DEMO_SERVER, ERAS

pytestmark = pytest.mark.anyio


def params(lab, role, **env):
    return StdioServerParameters(
        command=sys.executable,
        args=[str(DEMO_SERVER), "--manifest", str(DEMO_MANIFEST), "serve", "demo", "--role", role, "--lab", str(lab)],
        env=env or None,
    )


@pytest.mark.parametrize("era", ERAS)
async def test_stdio_server_filters_and_refuses_by_role(lab, era):
    async with Client(params(lab, "reader"), mode=era) as client:
        names = sorted(t.name for t in (await client.list_tools()).tools)
        refused = await client.call_tool("demo_write", {"text": "x"})
        allowed = await client.call_tool("demo_echo", {"text": "x"})
    assert names == ["demo_echo", "demo_list"]
    assert refused.is_error and "'reader'" in refused.content[0].text
    assert not allowed.is_error and allowed.structured_content == {"result": "x"}


async def test_role_from_environment(lab, monkeypatch):
    server = StdioServerParameters(
        command=sys.executable,
        args=[str(DEMO_SERVER), "--manifest", str(DEMO_MANIFEST), "serve", "demo", "--lab", str(lab)],
        env={"NODRIFT_ROLE": "writer", "PATH": "/usr/bin:/bin"},
    )
    async with Client(server) as client:
        names = sorted(t.name for t in (await client.list_tools()).tools)
    assert names == ["demo_crash", "demo_echo", "demo_write"]


async def test_stdio_audit_is_written_to_the_servers_database(lab):
    async with Client(params(lab, "writer")) as client:
        await client.call_tool("demo_write", {"text": "kept"})
        await client.call_tool("demo_list", {})
    from servers.audit import AuditLog

    rows = AuditLog(lab / "demo.db").query()
    assert [(r.tool, r.outcome) for r in rows] == [("demo_write", "ok"), ("demo_list", "refused")]

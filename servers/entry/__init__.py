"""Files for the SDK's own CLI: ``mcp run servers/entry/<server>_server.py`` (not named like the packages, which the SDK would shadow: it puts this folder on sys.path) and ``mcp dev ...``.

Each file holds a module-level ``mcp`` object (what the SDK looks for), built for the role in
``NODRIFT_ROLE`` (and ``NODRIFT_ARM``, ``NODRIFT_LAB``, ``NODRIFT_MANIFEST``), with the same
manifest check as ``nodrift serve``.
"""

from __future__ import annotations

import os

from servers.app import ServerConfig
from servers.cli import build_server
from servers.transports import stdout_to_stderr


def server_from_env(name: str):
    role = os.environ.get("NODRIFT_ROLE")
    if not role:
        raise SystemExit(f"set NODRIFT_ROLE to the caller's role before `mcp run` of the {name} server")
    with stdout_to_stderr():
        config = ServerConfig.create(role=role, arm=os.environ.get("NODRIFT_ARM"))
        return build_server(name, config).mcp

"""`mcp run servers/entry/navlab_server.py` (role from NODRIFT_ROLE)."""

from servers.entry import server_from_env

mcp = server_from_env("navlab")

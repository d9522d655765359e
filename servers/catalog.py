"""The servers nodrift can start, by name, imported only when asked for (navlab pulls in JAX).

The catalog imports no other module of `servers`: the role manifest checks the server names it
mentions against it, and `servers.app` (which the builders use) sits above the manifest.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

#: A server builder: takes a `servers.app.ServerConfig`, returns a `servers.app.NodriftServer`.
Builder = Callable[[Any], Any]

#: name -> "module:function" of a `Builder`.
SERVERS: dict[str, str] = {
    "cardstore": "servers.cardstore:build",
    "kkanbu": "servers.kkanbu:build",
    "navlab": "servers.navlab:build",
}
SERVER_NAMES = frozenset(SERVERS)

_extra: dict[str, Builder] = {}


def register(name: str, build: Builder) -> None:
    """Add a server (an extension, or a test's own server) under `name`."""
    _extra[name] = build


def available() -> list[str]:
    return sorted(set(SERVERS) | set(_extra))


def builder(name: str) -> Builder:
    if name in _extra:
        return _extra[name]
    if name not in SERVERS:
        raise KeyError(f"unknown server {name!r}; choose one of: {', '.join(available())}")
    module, attr = SERVERS[name].split(":")
    return getattr(importlib.import_module(module), attr)

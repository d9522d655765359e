"""The servers nodrift can start, by name, imported only when asked for (navlab pulls in JAX)."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from servers.app import NodriftServer, ServerConfig

#: name -> "module:function"; the function takes a `ServerConfig` and returns a `NodriftServer`.
SERVERS: dict[str, str] = {
    "cardstore": "servers.cardstore:build",
    "kkanbu": "servers.kkanbu:build",
    "navlab": "servers.navlab:build",
}
SERVER_NAMES = frozenset(SERVERS)

_extra: dict[str, Callable[["ServerConfig"], "NodriftServer"]] = {}


def register(name: str, build: Callable[["ServerConfig"], "NodriftServer"]) -> None:
    """Add a server (an extension, or a test's own server) under `name`."""
    _extra[name] = build


def available() -> list[str]:
    return sorted(set(SERVERS) | set(_extra))


def builder(name: str) -> Callable[["ServerConfig"], "NodriftServer"]:
    if name in _extra:
        return _extra[name]
    if name not in SERVERS:
        raise KeyError(f"unknown server {name!r}; choose one of: {', '.join(available())}")
    module, attr = SERVERS[name].split(":")
    return getattr(importlib.import_module(module), attr)

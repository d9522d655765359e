"""The store's tables as the rest of kkanbu sees them: node and edge columns, row -> model
converters, and ``ProfileStore``, the part of ``KkanbuStore``
that a profile and its graph use.

``ProfileStore`` is a Protocol so that the store can import profiles (``store.of_who`` hands them
out) while nothing below the store imports it: kkanbu has no import cycle.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Protocol

from .config import KkanbuConfig
from .models import Edge, Node, SnapshotInfo

NODE_COLS = ("id", "profile", "node_type", "content", "why", "source", "confidence", "metadata",
             "status", "created_at", "updated_at")
EDGE_COLS = ("id", "profile", "source_id", "target_id", "relation_type", "weight", "context",
             "status", "created_at")


def row_to_node(row: sqlite3.Row | tuple) -> Node:
    d = dict(zip(NODE_COLS, row))
    d["metadata"] = json.loads(d["metadata"] or "{}")
    return Node(**d)


def row_to_edge(row: sqlite3.Row | tuple) -> Edge:
    return Edge(**dict(zip(EDGE_COLS, row)))


class ProfileStore(Protocol):
    """What a profile uses of the ``KkanbuStore`` that holds it."""

    conn: sqlite3.Connection
    config: KkanbuConfig
    clock: Callable[[], str]

    def q(self, sql: str, params: tuple | list = ()) -> list[tuple]: ...

    def tx(self) -> AbstractContextManager[sqlite3.Connection]: ...

    def revision(self, profile: str) -> int: ...

    def bump(self, profile: str) -> int: ...

    def next_id(self, profile: str, kind: str) -> str: ...

    def freeze(self, profile: str, name: str = "") -> SnapshotInfo: ...

    def export(self, profile: str) -> dict: ...

    def snapshots(self, profile: str | None = None) -> list[SnapshotInfo]: ...

"""The audit log: every tool call a server receives, allowed or refused, in its own database.

Rows live in the ``audit_log`` table of the server's SQLite file (``cards.db`` for cardstore and
so on), so a lab's history travels with its data. ``nodrift audit`` reads them back.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import sqlite_utils
from pydantic import BaseModel

Outcome = Literal["ok", "error", "refused", "crash"]
ARGS_LIMIT = 2000  # characters of the arguments kept verbatim; the digest covers all of them

_SCHEMA = {
    "id": int,
    "ts": str,
    "server": str,
    "role": str,
    "arm": str,
    "client": str,
    "session": str,
    "tool": str,
    "args_digest": str,
    "args": str,
    "outcome": str,
    "error": str,
    "error_id": str,
    "traceback": str,
    "duration_ms": float,
}


class AuditRow(BaseModel):
    id: int
    ts: str
    server: str
    role: str
    arm: str
    client: str | None = None
    session: str | None = None
    tool: str
    args_digest: str
    args: str
    outcome: Outcome
    error: str | None = None
    error_id: str | None = None
    traceback: str | None = None
    duration_ms: float


def canonical_json(value: Any) -> str:
    """Key-sorted, compact JSON: the form every digest in nodrift is taken over."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, default=str)


def digest(value: Any) -> str:
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def connect(path: Path | str) -> sqlite_utils.Database:
    """A WAL-mode connection that waits for writers instead of failing (shared by the stores)."""
    conn = sqlite3.connect(str(path), timeout=30, check_same_thread=False, isolation_level=None)
    db = sqlite_utils.Database(conn)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA busy_timeout=30000")
    return db


class AuditLog:
    """Append and query audit rows in one SQLite file."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._db = connect(self.path)
        if "audit_log" not in self._db.table_names():
            self._db["audit_log"].create(_SCHEMA, pk="id", not_null={"ts", "server", "role", "tool", "outcome"})
            self._db["audit_log"].create_index(["ts"])
            self._db["audit_log"].create_index(["role", "tool"])

    def record(
        self,
        *,
        server: str,
        role: str,
        arm: str,
        tool: str,
        arguments: Any,
        outcome: Outcome,
        duration_ms: float,
        client: str | None = None,
        session: str | None = None,
        error: str | None = None,
        error_id: str | None = None,
        traceback: str | None = None,
    ) -> None:
        text = canonical_json(arguments)
        row = {
            "ts": now_iso(),
            "server": server,
            "role": role,
            "arm": arm,
            "client": client,
            "session": session,
            "tool": tool,
            "args_digest": hashlib.sha256(text.encode()).hexdigest(),
            "args": text if len(text) <= ARGS_LIMIT else text[:ARGS_LIMIT] + "…[truncated]",
            "outcome": outcome,
            "error": error,
            "error_id": error_id,
            "traceback": traceback,
            "duration_ms": round(duration_ms, 3),
        }
        with self._lock:
            self._db["audit_log"].insert(row)

    def query(
        self,
        *,
        role: str | None = None,
        tool: str | None = None,
        since: str | None = None,
        outcome: str | None = None,
        limit: int = 1000,
    ) -> list[AuditRow]:
        where, params = [], []
        for column, value in (("role", role), ("tool", tool), ("outcome", outcome)):
            if value:
                where.append(f"{column} = ?")
                params.append(value)
        if since:
            where.append("ts >= ?")
            params.append(since)
        sql = "select * from audit_log"
        if where:
            sql += " where " + " and ".join(where)
        sql += " order by ts, id limit ?"
        with self._lock:
            rows = list(self._db.query(sql, [*params, limit]))
        return [AuditRow(**row) for row in rows]


def read_lab_audit(paths: Iterable[Path], **filters: Any) -> list[AuditRow]:
    """Audit rows of several server databases, merged in time order."""
    rows: list[AuditRow] = []
    for path in paths:
        if path.exists():
            db = sqlite_utils.Database(path)
            if "audit_log" in db.table_names():
                rows.extend(AuditLog(path).query(**filters))
    return sorted(rows, key=lambda r: (r.ts, r.server, r.id))

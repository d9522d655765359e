"""`connect`: the one place in nodrift that opens a SQLite connection.

Every store gets the same set-up, so a lab's files behave alike whoever opens them:
- ``isolation_level=None``: the driver never begins transactions behind our back; `Database.transaction`
  decides where they begin (``BEGIN IMMEDIATE``) and end.
- ``check_same_thread=False``: servers call stores from worker threads; the transaction lock in
  `Database` keeps one thread's statements out of another's transaction.
- busy timeout: a writer waits for another process's write instead of failing at once.
- WAL with ``synchronous=NORMAL`` (files only): readers never block the writer, and a commit survives a
  crash of the process (only a power cut can lose the last commits).
- ``foreign_keys=ON``: SQLite leaves them off by default; a store that declares one means it.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from pathlib import Path

from sqlstore.database import Database
from sqlstore.errors import Busy


def connect(path: str | Path, *, busy_timeout_s: float = 60.0, what: str | None = None,
            busy_error: Callable[[str], Exception] = Busy) -> Database:
    """Open (creating if needed) the file at `path`, or ``":memory:"``.

    `what` names the store in error messages ("the card store"); `busy_error(message)` builds the
    exception raised when a write waited past the busy timeout (a store passes its own error class).
    """
    name = str(path)
    conn = sqlite3.connect(name, timeout=busy_timeout_s, isolation_level=None, check_same_thread=False)
    if name != ":memory:":
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute("PRAGMA synchronous = NORMAL")
    conn.execute("PRAGMA foreign_keys = ON")
    return Database(conn, path=name, busy_timeout_s=busy_timeout_s, what=what or f"database {name}",
                    busy_error=busy_error)

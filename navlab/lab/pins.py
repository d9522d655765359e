"""Pins: values a lab fixes the first time it needs them and keeps from then on (``navlab.db``, ``pins``).

The evaluation hash is pinned the first time a lab checks an envelope, so a later change of the
evaluation code is caught instead of silently moving every comparison.
"""

from __future__ import annotations

from pathlib import Path

import sqlstore

# Labs from before sqlstore have the table (NavLab created it) without a record of it, hence IF NOT EXISTS.
SCHEMA = sqlstore.Migrations(
    "navlab.pins",
    sqlstore.Migration("0001_pins", "CREATE TABLE IF NOT EXISTS pins (name TEXT PRIMARY KEY, value TEXT NOT NULL)"),
)
"""The pins' named migrations in navlab.db, in order (never edit one that shipped; add the next)."""


class Pins:
    """`Pins(db_path)` opens the lab's pins in ``navlab.db``."""

    def __init__(self, db_path: str | Path):
        self.db = sqlstore.connect(db_path, busy_timeout_s=60, what=f"the lab pins {db_path}")
        SCHEMA.apply(self.db)

    def pin(self, name: str, value: str) -> str:
        """The value pinned as `name`, pinning `value` if there is none yet (the first caller wins)."""
        pinned = self.get(name)
        if pinned is not None:
            return pinned
        with self.db.transaction() as conn:
            conn.execute("INSERT OR IGNORE INTO pins (name, value) VALUES (?, ?)", (name, value))
            return conn.execute("SELECT value FROM pins WHERE name = ?", (name,)).fetchone()[0]

    def get(self, name: str) -> str | None:
        row = self.db.conn.execute("SELECT value FROM pins WHERE name = ?", (name,)).fetchone()
        return row[0] if row else None

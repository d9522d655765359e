"""The card store's schema and its event chain, on sqlstore (connection, transactions, migrations).

Events table: one row per event, `(subject, n)` unique, n counting 1, 2, ... per subject (a card id
or `stream:<name>`). `hash = sha256(prev_hash_hex || canonical_json(body))` with
`body = {subject, n, kind, at, payload}` and `prev_hash` of the first event = 64 zeros. Triggers
refuse UPDATE and DELETE on `events`. The `cards` and `streams` tables are caches of the
projection, rewritten in the same transaction as each event; `verify` rebuilds and compares them.
The `cards` cache keeps the summary state as JSON plus dedicated columns (0004) that progression
and list read without decoding it.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from contextlib import AbstractContextManager
from pathlib import Path

import sqlstore
from cards.errors import InvalidInput, StoreBusy
from cards.projection import CARD_COLUMNS, cache_columns
from cards.validate import MAX_EVENT_BYTES
from sqlstore import canonical_json

GENESIS = "0" * 64
TRIGGERS = ("events_no_update", "events_no_delete")


def _backfill_card_columns(db: sqlstore.Database) -> None:
    """Fill the 0004 columns of cards cached before them, from their cached state (verdicts are left
    uncached: reads compute them until the card's next event)."""
    sets = ", ".join(f"{c} = ?" for c in CARD_COLUMNS)
    for card_id, state in db.conn.execute("SELECT card_id, state FROM cards").fetchall():
        cols = cache_columns(json.loads(state))
        db.conn.execute(f"UPDATE cards SET {sets} WHERE card_id = ?", (*(cols[c] for c in CARD_COLUMNS), card_id))


SCHEMA = sqlstore.Migrations(
    "cards",
    sqlstore.Migration(
        "0001_events",
        """CREATE TABLE events (
            seq INTEGER PRIMARY KEY AUTOINCREMENT,
            subject TEXT NOT NULL,
            n INTEGER NOT NULL,
            kind TEXT NOT NULL,
            at TEXT NOT NULL,
            payload TEXT NOT NULL,
            prev_hash TEXT NOT NULL,
            hash TEXT NOT NULL,
            UNIQUE (subject, n)
        )""",
        """CREATE TRIGGER events_no_update BEFORE UPDATE ON events
           BEGIN SELECT RAISE(ABORT, 'events are append-only: UPDATE refused'); END""",
        """CREATE TRIGGER events_no_delete BEFORE DELETE ON events
           BEGIN SELECT RAISE(ABORT, 'events are append-only: DELETE refused'); END""",
    ),
    sqlstore.Migration(
        "0002_caches",
        """CREATE TABLE streams (
            name TEXT PRIMARY KEY, paradigm TEXT NOT NULL, anchor TEXT,
            created_at TEXT NOT NULL, head_n INTEGER NOT NULL, head_hash TEXT NOT NULL
        )""",
        """CREATE TABLE cards (
            card_id TEXT PRIMARY KEY, stream TEXT NOT NULL, batch INTEGER NOT NULL,
            arm TEXT NOT NULL, title TEXT NOT NULL, parent TEXT NOT NULL, stage TEXT NOT NULL,
            head_n INTEGER NOT NULL, head_hash TEXT NOT NULL,
            created_at TEXT NOT NULL, updated_at TEXT NOT NULL,
            state TEXT NOT NULL
        )""",
        "CREATE INDEX cards_stream ON cards (stream, batch)",
        "CREATE INDEX cards_stage ON cards (stage)",
    ),
    sqlstore.Migration(
        "0003_search",
        "CREATE VIRTUAL TABLE search USING fts5(subject UNINDEXED, kind UNINDEXED, n UNINDEXED, body)",
    ),
    sqlstore.Migration(
        "0004_card_columns",
        "ALTER TABLE cards ADD COLUMN axis TEXT",
        "ALTER TABLE cards ADD COLUMN clause TEXT",
        "ALTER TABLE cards ADD COLUMN n_seeds INTEGER NOT NULL DEFAULT 0",
        "ALTER TABLE cards ADD COLUMN composite_mean REAL",
        "ALTER TABLE cards ADD COLUMN composite_std REAL",
        "ALTER TABLE cards ADD COLUMN ci_low REAL",
        "ALTER TABLE cards ADD COLUMN ci_high REAL",
        "ALTER TABLE cards ADD COLUMN verdict_inputs TEXT NOT NULL DEFAULT '{}'",
        "ALTER TABLE cards ADD COLUMN verdict TEXT",
        "ALTER TABLE cards ADD COLUMN verdict_reference REAL",
        _backfill_card_columns,
    ),
)
"""The card store's named migrations, in order (never edit one that shipped; add the next)."""


def event_hash(prev_hash: str, subject: str, n: int, kind: str, at: str, payload: dict) -> str:
    """sha256(prev_hash || canonical_json({subject, n, kind, at, payload})) as hex."""
    body = canonical_json({"subject": subject, "n": n, "kind": kind, "at": at, "payload": payload})
    return hashlib.sha256(prev_hash.encode("ascii") + body.encode("utf-8")).hexdigest()


def connect(path: str | Path, busy_timeout_s: float = 60.0) -> sqlstore.Database:
    """Open (creating if needed) the store file, or ':memory:', and bring its schema up to date."""
    db = sqlstore.connect(path, busy_timeout_s=busy_timeout_s, what="the card store", busy_error=StoreBusy)
    SCHEMA.apply(db)
    return db


def transaction(db: sqlstore.Database) -> AbstractContextManager[sqlite3.Connection]:
    """One write (``BEGIN IMMEDIATE``, a savepoint when nested); raises StoreBusy past the busy timeout."""
    return db.transaction()

def head(conn: sqlite3.Connection, subject: str) -> tuple[int, str]:
    """(n, hash) of a subject's latest event, or (0, GENESIS)."""
    row = conn.execute(
        "SELECT n, hash FROM events WHERE subject = ? ORDER BY n DESC LIMIT 1", (subject,)
    ).fetchone()
    return (row[0], row[1]) if row else (0, GENESIS)


def append_event(conn: sqlite3.Connection, subject: str, kind: str, at: str, payload: dict, search_text: str = "") -> dict:
    """Append one event to `subject`'s chain (caller holds the transaction); returns the stored row as a dict."""
    body = canonical_json(payload)
    if len(body.encode("utf-8")) > MAX_EVENT_BYTES:
        raise InvalidInput(
            f"event {kind!r} for {subject!r} is {len(body.encode('utf-8'))} bytes of JSON, over the "
            f"{MAX_EVENT_BYTES}-byte limit per event; split it or shorten its text"
        )
    n, prev = head(conn, subject)
    n += 1
    digest = event_hash(prev, subject, n, kind, at, payload)
    conn.execute(
        "INSERT INTO events (subject, n, kind, at, payload, prev_hash, hash) VALUES (?, ?, ?, ?, ?, ?, ?)",
        (subject, n, kind, at, body, prev, digest),
    )
    if search_text:
        conn.execute("INSERT INTO search (subject, kind, n, body) VALUES (?, ?, ?, ?)", (subject, kind, n, search_text))
    return {"subject": subject, "n": n, "kind": kind, "at": at, "payload": payload, "prev_hash": prev, "hash": digest}


def events_of(conn: sqlite3.Connection, subject: str) -> list[dict]:
    """All events of one subject in chain order, payload decoded."""
    rows = conn.execute(
        "SELECT subject, n, kind, at, payload, prev_hash, hash FROM events WHERE subject = ? ORDER BY n", (subject,)
    ).fetchall()
    return [
        {"subject": s, "n": n, "kind": k, "at": at, "payload": json.loads(p), "prev_hash": ph, "hash": h}
        for s, n, k, at, p, ph, h in rows
    ]


def missing_triggers(conn: sqlite3.Connection) -> list[str]:
    """Names of the immutability triggers that are absent from the file."""
    present = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'")}
    return [t for t in TRIGGERS if t not in present]

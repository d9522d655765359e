"""Named, versioned migrations, recorded per namespace in one ``migrations`` table of each file.

A store declares its schema as `Migrations(namespace, Migration(name, *steps), ...)` and calls
`apply(db)` when it opens the file. Names sort in the order they apply ("0001_jobs", "0002_...");
a migration that was applied is never changed, only followed by another. Several stores share a file
(navlab.db holds the job queue, review, toolkit and pins; every server file holds the audit log), so
each records under its own namespace.

All pending migrations of a namespace apply in one transaction: when a step fails, the file is left
as it was, with nothing recorded. Opening a file that is up to date takes no write lock.

Files written before sqlstore kept ``migrations(name, applied_at)`` without a namespace (cards.db,
kkanbu.db). The first open converts that table in place; its rows wait under the empty namespace
until the store whose migration names they carry adopts them, so the history is kept, not re-run.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import datetime, timezone

from sqlstore.database import Database
from sqlstore.errors import MigrationError

Step = str | Callable[[Database], None]
"""One SQL statement, or a function of the database (for data migrations and sqlite-utils DDL)."""

_TABLE = ("CREATE TABLE IF NOT EXISTS migrations (namespace TEXT NOT NULL, name TEXT NOT NULL, "
          "applied_at TEXT NOT NULL, PRIMARY KEY (namespace, name))")
_LEGACY = ""
"""The namespace of rows recorded before namespaces existed, until their store adopts them."""


class Migration:
    """One named step of a schema: SQL statements and/or functions, applied together."""

    def __init__(self, name: str, *steps: Step):
        if not name or not steps:
            raise MigrationError(f"migration {name!r} needs a name and at least one step")
        self.name = name
        self.steps = steps

    def __repr__(self) -> str:
        return f"Migration({self.name!r})"


class Migrations:
    """The ordered migrations of one namespace (one store's schema)."""

    def __init__(self, namespace: str, *migrations: Migration):
        names = [m.name for m in migrations]
        if not namespace:
            raise MigrationError("a migration namespace must not be empty (it names the store)")
        if len(set(names)) != len(names):
            raise MigrationError(f"namespace {namespace!r} lists a migration name twice: {names}")
        self.namespace = namespace
        self.migrations = migrations

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.migrations]

    def applied(self, db: Database) -> list[str]:
        """Names recorded for this namespace in `db`, in the order they were applied."""
        if "namespace" not in _columns(db):
            return []
        with db.lock:
            rows = db.conn.execute("SELECT name FROM migrations WHERE namespace = ? ORDER BY rowid",
                                   (self.namespace,)).fetchall()
        return [r[0] for r in rows]

    def apply(self, db: Database) -> list[str]:
        """Apply the missing migrations in order, each recorded; returns the names applied now."""
        if set(self.names) <= set(self.applied(db)):
            return []
        applied = []
        with db.transaction() as conn:
            _ensure_table(db)
            marks = ", ".join("?" * len(self.names))
            conn.execute(f"UPDATE migrations SET namespace = ? WHERE namespace = ? AND name IN ({marks})",
                         (self.namespace, _LEGACY, *self.names))
            done = set(self.applied(db))
            for migration in self.migrations:
                if migration.name in done:
                    continue
                try:
                    for step in migration.steps:
                        conn.execute(step) if isinstance(step, str) else step(db)
                except Exception as exc:
                    raise MigrationError(
                        f"migration {self.namespace}/{migration.name} failed on {db.what} "
                        f"({type(exc).__name__}: {exc}); nothing of this open was applied, the file is as it "
                        "was — restore it from a copy if it was edited by hand, or report the bug") from exc
                conn.execute("INSERT INTO migrations (namespace, name, applied_at) VALUES (?, ?, ?)",
                             (self.namespace, migration.name, datetime.now(timezone.utc).isoformat()))
                applied.append(migration.name)
        return applied


def _columns(db: Database) -> list[str]:
    return [r[1] for r in db.conn.execute("PRAGMA table_info(migrations)")]


def _ensure_table(db: Database) -> None:
    """Create the table, or convert a pre-sqlstore one (its rows go to the legacy namespace)."""
    columns = _columns(db)
    if columns and "namespace" not in columns:
        db.conn.execute("ALTER TABLE migrations RENAME TO migrations_before_sqlstore")
        db.conn.execute(_TABLE)
        db.conn.execute("INSERT INTO migrations (namespace, name, applied_at) "
                        "SELECT ?, name, applied_at FROM migrations_before_sqlstore", (_LEGACY,))
        db.conn.execute("DROP TABLE migrations_before_sqlstore")
    else:
        db.conn.execute(_TABLE)

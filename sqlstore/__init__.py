"""sqlstore: the one SQLite layer every nodrift store is built on.

Each store (cards, kkanbu, the navlab job queue, review, toolkit and pins, the audit log, the HTTP
tokens) keeps only its schema and its queries; what they all need lives here, once:

- `connect(path)`: the only place that opens a SQLite connection (WAL, busy timeout, foreign keys,
  autocommit so that we decide where transactions begin, usable from several threads).
- `Database.transaction()`: re-entrant; the outermost level is ``BEGIN IMMEDIATE``, inner levels are
  savepoints, so a nested failure undoes only its own part.
- `Migrations`: named, versioned migrations per namespace, recorded in one ``migrations`` table.
- `canonical_json`: the one serialisation every digest and hash chain is taken over.

`Database` is a `sqlite_utils.Database`, so a store may use sqlite-utils' table helpers as well.
"""

from sqlstore.canonical import NotCanonical, canonical_json
from sqlstore.connection import Database, connect
from sqlstore.errors import Busy, MigrationError, SqlstoreError
from sqlstore.migrations import Migration, Migrations

__all__ = [
    "Busy", "Database", "Migration", "MigrationError", "Migrations", "NotCanonical", "SqlstoreError",
    "canonical_json", "connect",
]

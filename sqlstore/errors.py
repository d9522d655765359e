"""The errors of the SQLite layer; stores may ask `connect` to raise their own error when busy."""

from __future__ import annotations

import sqlite3


class SqlstoreError(Exception):
    """Root of the errors sqlstore raises itself (SQLite's own errors pass through unchanged)."""


class Busy(SqlstoreError, sqlite3.OperationalError):
    """Another writer held the database past the busy timeout (an OperationalError too, as SQLite's
    own 'database is locked' was before)."""


class MigrationError(SqlstoreError):
    """A migration list that cannot be applied (duplicate names, a file from newer code, a failing step)."""

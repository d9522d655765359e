"""`Database`: a sqlite-utils database with the one re-entrant write transaction every store uses.

sqlite-utils' own `atomic()` begins with a deferred ``BEGIN``: two processes that both read and then
write deadlock, one of them failing with "database is locked" at once, whatever the busy timeout.
``BEGIN IMMEDIATE`` takes the write lock first, so concurrent writers queue for up to the busy
timeout instead. Nested transactions are savepoints: a failure inside undoes that level only, and
the caller decides whether the outer level goes on. One lock per connection keeps other threads'
statements out of an open transaction.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import sqlite_utils

from sqlstore.errors import SqlstoreError

_BUSY_CODES = (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED)


def _is_busy(exc: sqlite3.OperationalError) -> bool:
    code = getattr(exc, "sqlite_errorcode", None)
    return code is not None and code & 0xFF in _BUSY_CODES


class Database(sqlite_utils.Database):
    """One connection, opened by `sqlstore.connect`; use `transaction()` for every write that must be atomic."""

    def __init__(self, conn: sqlite3.Connection, *, path: str, busy_timeout_s: float, what: str,
                 busy_error: Callable[[str], Exception]):
        # Plugins of the environment must not change how nodrift's files are opened.
        super().__init__(conn, execute_plugins=False)
        self.path = path
        self.busy_timeout_s = busy_timeout_s
        self.what = what
        self.lock = threading.RLock()
        self._busy_error = busy_error
        self._depth = 0

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` ... ``COMMIT`` (``ROLLBACK`` on any exception); nested: a savepoint."""
        with self.lock:
            outer = self._depth == 0
            savepoint = f"sqlstore_{self._depth}"
            if outer:
                self._begin()
            else:
                self.conn.execute(f"SAVEPOINT {savepoint}")
            self._depth += 1
            try:
                yield self.conn
            except BaseException:
                # An error such as RAISE(ROLLBACK) may have ended the whole transaction already.
                if self.conn.in_transaction:
                    if outer:
                        self.conn.execute("ROLLBACK")
                    else:
                        self.conn.execute(f"ROLLBACK TO {savepoint}")
                        self.conn.execute(f"RELEASE {savepoint}")
                raise
            else:
                if outer:
                    self._commit()
                else:
                    self.conn.execute(f"RELEASE {savepoint}")
            finally:
                self._depth -= 1

    def _busy(self, doing: str, exc: sqlite3.OperationalError) -> Exception:
        return self._busy_error(f"{self.what} stayed locked by another writer past the busy timeout "
                                f"({self.busy_timeout_s:g} s) while {doing} ({exc}); retry the call")

    def _begin(self) -> None:
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if _is_busy(exc):
                raise self._busy("beginning a write", exc) from None
            raise

    def _commit(self) -> None:
        if not self.conn.in_transaction:
            raise SqlstoreError(f"the transaction on {self.what} was ended early by SQLite (an error rolled it "
                                "back); what it wrote is lost — retry the call")
        try:
            self.conn.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")
            if _is_busy(exc):
                raise self._busy("committing", exc) from None
            raise

"""The re-entrant transaction: savepoints inside, BEGIN IMMEDIATE outside, and a real second writer."""

import subprocess
import sys
import time
from pathlib import Path

import pytest

import sqlstore

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def db(tmp_path):
    db = sqlstore.connect(tmp_path / "t.db", busy_timeout_s=10)
    db.execute("CREATE TABLE t (x TEXT)")
    yield db
    db.close()


def rows(db):
    return [r[0] for r in db.execute("SELECT x FROM t ORDER BY rowid")]


def test_connection_is_wal_autocommit_with_foreign_keys(db):
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert db.execute("PRAGMA busy_timeout").fetchone()[0] == 10_000
    assert db.conn.isolation_level is None


def test_a_failing_inner_level_rolls_back_only_its_own_writes(db):
    with db.transaction() as conn:
        conn.execute("INSERT INTO t VALUES ('outer-before')")
        with pytest.raises(RuntimeError):
            with db.transaction():
                conn.execute("INSERT INTO t VALUES ('inner')")
                raise RuntimeError("inner fails")
        with db.transaction():
            conn.execute("INSERT INTO t VALUES ('inner-ok')")
        conn.execute("INSERT INTO t VALUES ('outer-after')")
    assert rows(db) == ["outer-before", "inner-ok", "outer-after"]


def test_a_failing_outer_level_rolls_back_everything_inner_included(db):
    with pytest.raises(RuntimeError):
        with db.transaction() as conn:
            conn.execute("INSERT INTO t VALUES ('outer')")
            with db.transaction():
                conn.execute("INSERT INTO t VALUES ('inner, committed to the outer level')")
            raise RuntimeError("outer fails")
    assert rows(db) == [] and not db.conn.in_transaction
    with db.transaction() as conn:  # the connection is usable again
        conn.execute("INSERT INTO t VALUES ('next')")
    assert rows(db) == ["next"]


def test_the_outer_level_takes_the_write_lock_at_once(db, tmp_path):
    other = sqlstore.connect(tmp_path / "t.db", busy_timeout_s=0.1)
    with db.transaction():  # no write yet, but BEGIN IMMEDIATE already holds the lock
        with pytest.raises(sqlstore.Busy, match="past the busy timeout"):
            with other.transaction():
                pass
    other.close()


HOLDER = r"""
import sys, time
import sqlstore
db = sqlstore.connect(sys.argv[1], busy_timeout_s=10)
with db.transaction() as conn:
    conn.execute("INSERT INTO t VALUES ('from the other process')")
    print("holding", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def hold_write_lock(path, seconds):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path), str(seconds)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "holding"
    return proc


def test_the_busy_timeout_lets_a_second_process_write(db, tmp_path):
    proc = hold_write_lock(tmp_path / "t.db", 1.0)
    started = time.monotonic()
    with db.transaction() as conn:  # waits for the other process's commit instead of failing
        conn.execute("INSERT INTO t VALUES ('from this process')")
    assert time.monotonic() - started > 0.5
    assert proc.wait(timeout=30) == 0
    assert rows(db) == ["from the other process", "from this process"]


class StoreBusy(Exception):
    pass


def test_past_the_busy_timeout_the_store_gets_its_own_error(tmp_path, db):
    impatient = sqlstore.connect(tmp_path / "t.db", busy_timeout_s=0.2, what="the test store", busy_error=StoreBusy)
    proc = hold_write_lock(tmp_path / "t.db", 2.0)
    with pytest.raises(StoreBusy, match="the test store stayed locked .* retry the call"):
        with impatient.transaction():
            pass
    assert proc.wait(timeout=30) == 0
    with impatient.transaction() as conn:  # nothing left open: it writes once the other is done
        conn.execute("INSERT INTO t VALUES ('later')")
    assert rows(db) == ["from the other process", "later"]
    impatient.close()

"""Named migrations: once, in order, per namespace; a failure leaves the file as it was."""

import pytest

import sqlstore
from sqlstore import Migration, Migrations


def logging_step(label):
    def step(db):
        db.conn.execute("INSERT INTO log VALUES (?)", (label,))
    return step


@pytest.fixture
def db(tmp_path):
    db = sqlstore.connect(tmp_path / "m.db")
    db.execute("CREATE TABLE log (what TEXT)")
    yield db
    db.close()


def log(db):
    return [r[0] for r in db.execute("SELECT what FROM log ORDER BY rowid")]


def tables(db):
    return sorted(db.table_names())


def recorded(db):
    return [tuple(r) for r in db.execute("SELECT namespace, name FROM migrations ORDER BY rowid")]


def test_migrations_apply_once_and_in_order(db, tmp_path):
    schema = Migrations("shop", Migration("0001_items", "CREATE TABLE items (id INTEGER PRIMARY KEY)",
                                          logging_step("1")),
                        Migration("0002_price", "ALTER TABLE items ADD COLUMN price REAL", logging_step("2")))
    assert schema.apply(db) == ["0001_items", "0002_price"]
    assert schema.apply(db) == []
    assert schema.apply(sqlstore.connect(tmp_path / "m.db")) == []  # another connection, a later open
    assert log(db) == ["1", "2"] and schema.applied(db) == ["0001_items", "0002_price"]
    # A later version of the code adds the next migration: only that one runs.
    newer = Migrations("shop", *schema.migrations, Migration("0003_stock", "ALTER TABLE items ADD COLUMN stock INTEGER",
                                                             logging_step("3")))
    assert newer.apply(db) == ["0003_stock"] and log(db) == ["1", "2", "3"]
    assert [r[1] for r in db.execute("PRAGMA table_info(items)")] == ["id", "price", "stock"]


def test_namespaces_in_one_file_are_recorded_apart(db):
    jobs = Migrations("jobs", Migration("0001_init", "CREATE TABLE jobs (id TEXT)"))
    review = Migrations("review", Migration("0001_init", "CREATE TABLE reviews (id TEXT)"))
    assert jobs.apply(db) == ["0001_init"]
    assert review.apply(db) == ["0001_init"]  # the same name in another namespace is another migration
    assert recorded(db) == [("jobs", "0001_init"), ("review", "0001_init")]
    assert {"jobs", "reviews"} <= set(tables(db))


def test_a_failing_migration_leaves_nothing_half_applied(db):
    broken = Migrations("shop", Migration("0001_items", "CREATE TABLE items (id INTEGER)", logging_step("1")),
                        Migration("0002_broken", "CREATE TABLE stock (id INTEGER)", "ALTER TABLE nowhere ADD COLUMN x"))
    before = tables(db)
    with pytest.raises(sqlstore.MigrationError, match="shop/0002_broken failed .*no such table: nowhere"):
        broken.apply(db)
    assert tables(db) == before and log(db) == [] and not db.conn.in_transaction
    fixed = Migrations("shop", broken.migrations[0], Migration("0002_broken", "CREATE TABLE stock (id INTEGER)"))
    assert fixed.apply(db) == ["0001_items", "0002_broken"]
    assert {"items", "stock"} <= set(tables(db)) and log(db) == ["1"]


def test_an_up_to_date_file_opens_while_another_writer_holds_the_lock(db, tmp_path):
    schema = Migrations("shop", Migration("0001_items", "CREATE TABLE items (id INTEGER)"))
    schema.apply(db)
    impatient = sqlstore.connect(tmp_path / "m.db", busy_timeout_s=0.1)
    with db.transaction():
        assert schema.apply(impatient) == []  # nothing pending: no write lock needed
    impatient.close()


def test_the_pre_sqlstore_table_is_converted_and_its_rows_adopted(db):
    # What cards.db and kkanbu.db held before sqlstore: migrations(name, applied_at), no namespace.
    db.execute("CREATE TABLE migrations (name TEXT PRIMARY KEY, applied_at TEXT NOT NULL)")
    db.execute("INSERT INTO migrations VALUES ('0001_events', '2026-12-13 10:00:00')")
    db.execute("CREATE TABLE events (x)")
    other = Migrations("audit", Migration("0001_audit_log", "CREATE TABLE audit_log (x)"))
    cards = Migrations("cards", Migration("0001_events", "CREATE TABLE events (x)"),
                       Migration("0002_caches", "CREATE TABLE caches (x)"))
    assert other.apply(db) == ["0001_audit_log"]  # another store may open the file first
    assert cards.apply(db) == ["0002_caches"]  # 0001_events is adopted, not re-run
    assert recorded(db) == [("cards", "0001_events"), ("audit", "0001_audit_log"), ("cards", "0002_caches")]
    assert db.execute("SELECT applied_at FROM migrations WHERE name = '0001_events'").fetchone()[0] == "2026-12-13 10:00:00"
    assert "migrations_before_sqlstore" not in tables(db)


def test_a_name_listed_twice_is_refused():
    with pytest.raises(sqlstore.MigrationError, match="twice"):
        Migrations("shop", Migration("0001_a", "SELECT 1"), Migration("0001_a", "SELECT 2"))

"""The shared toolkit: a diagnostic written in one card's workspace, promoted for every analyst.

    lab/toolkit/<name>.py   the plugin file, copied from the workspace when proposed (sha256 kept)
    navlab.db, toolkit      one row per name: pending | promoted, card, description, who and when

`propose` copies the workspace plugin that registers diagnostic ``name`` (found statically) after it
imported cleanly in a separate process; `promote` (the operator's, enforced by the role manifest)
makes it runnable by everyone; `load_promoted` imports every promoted file in a ``diagnose`` job,
each checked against its recorded hash, before the card's own plugins. A built-in name cannot be
proposed, a promoted one cannot be replaced (propose under a new name), a pending one can be.
The whole file loads, so ``registers`` lists everything it brings along.
"""

from __future__ import annotations

import json
import re
import shutil
import sqlite3
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

import sqlstore
from navlab.lab import components
from navlab.sim.errors import NavlabError
from navlab.lab.processes import run_python_check
from navlab.lab.sandbox import JailError
from navlab.sim.files import sha256_file

NAME = re.compile(r"^[a-z][a-z0-9-]{0,47}$")
# Labs from before sqlstore have the table without a record of it, hence IF NOT EXISTS in 0001.
SCHEMA = sqlstore.Migrations(
    "navlab.toolkit",
    sqlstore.Migration(
        "0001_toolkit",
        """CREATE TABLE IF NOT EXISTS toolkit (
            name TEXT PRIMARY KEY,
            state TEXT NOT NULL,
            description TEXT NOT NULL,
            card_id TEXT NOT NULL,
            source TEXT NOT NULL,
            sha256 TEXT NOT NULL,
            registers TEXT NOT NULL,
            proposed_by TEXT NOT NULL,
            proposed_at REAL NOT NULL,
            promoted_by TEXT,
            promoted_at REAL
        )""",
    ),
)
"""The toolkit's named migrations in navlab.db, in order (never edit one that shipped; add the next)."""


class ToolkitError(NavlabError):
    """A toolkit proposal, promotion or load that cannot be done."""


class ToolkitEntry(BaseModel):
    name: str
    state: Literal["pending", "promoted"]
    description: str
    card_id: str = Field(description="the card whose workspace it came from")
    source: str = Field(description="the workspace file it was copied from")
    file: str = Field(description="the copy in lab/toolkit/")
    sha256: str
    registers: list[str] = Field(description="every 'kind/name' the file registers (all load with it)")
    proposed_by: str
    proposed_at: str
    promoted_by: str | None = None
    promoted_at: str | None = None


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="seconds")


class Toolkit:
    """The lab's toolkit: `Toolkit(lab_root)` opens ``navlab.db`` and ``toolkit/``."""

    def __init__(self, lab_root: str | Path):
        self.root = Path(lab_root).resolve()
        self.dir = self.root / "toolkit"
        self.db = sqlstore.connect(self.root / "navlab.db", busy_timeout_s=60,
                                   what=f"the toolkit {self.root / 'navlab.db'}")
        self.conn = self.db.conn
        self.conn.row_factory = sqlite3.Row
        SCHEMA.apply(self.db)

    def path(self, name: str) -> Path:
        return self.dir / f"{name}.py"

    def _entry(self, row: sqlite3.Row) -> ToolkitEntry:
        return ToolkitEntry(name=row["name"], state=row["state"], description=row["description"],
                            card_id=row["card_id"], source=row["source"], file=str(self.path(row["name"])),
                            sha256=row["sha256"], registers=json.loads(row["registers"]),
                            proposed_by=row["proposed_by"], proposed_at=_iso(row["proposed_at"]),
                            promoted_by=row["promoted_by"], promoted_at=_iso(row["promoted_at"]))

    def get(self, name: str) -> ToolkitEntry:
        row = self.conn.execute("SELECT * FROM toolkit WHERE name = ?", (name,)).fetchone()
        if row is None:
            known = [e.name for e in self.list()]
            raise ToolkitError(f"no toolkit entry {name!r}; entries: {', '.join(known) or 'none'} "
                               "(propose one from a workspace plugin first)")
        return self._entry(row)

    def list(self, state: str | None = None) -> list[ToolkitEntry]:
        rows = self.conn.execute("SELECT * FROM toolkit" + (" WHERE state = ?" if state else "") + " ORDER BY name",
                                 (state,) if state else ()).fetchall()
        return [self._entry(r) for r in rows]

    def promoted_names(self) -> list[str]:
        return [e.name for e in self.list("promoted")]

    # -- propose and promote ---------------------------------------------------------------------

    def propose(self, card_id: str, workspace: Path, name: str, description: str, proposer: str) -> ToolkitEntry:
        """Copy the workspace plugin that registers diagnostic `name` into the toolkit, pending."""
        import navlab.lab.diagnostics  # noqa: F401  (the built-in names)

        if not NAME.match(name):
            raise ToolkitError(f"toolkit name {name!r} must be lower-case letters, digits and '-' (at most 48)")
        if not description.strip():
            raise ToolkitError("a proposal needs a description: what the diagnostic measures and how to read it")
        if components.known("diagnostic", name) and components.get("diagnostic", name).source == "navlab":
            raise ToolkitError(f"{name!r} is a built-in diagnostic; give the plugin's diagnostic another name")
        files = [p for p in sorted((workspace / "plugins").glob("*.py"))
                 if ("diagnostic", name) in components.declared_in(p)]
        if not files:
            found = sorted(n for k, n in components.declared(workspace) if k == "diagnostic")
            raise ToolkitError(f"no plugin of workspace {card_id!r} registers diagnostic {name!r}; its plugins "
                               f"register: {', '.join(found) or 'no diagnostics'} — register it with "
                               f"navlab.lab.components.register('diagnostic', {name!r}, ...)")
        source = files[0]
        row = self.conn.execute("SELECT state FROM toolkit WHERE name = ?", (name,)).fetchone()
        if row is not None and row["state"] == "promoted":
            raise ToolkitError(f"toolkit diagnostic {name!r} is promoted already; propose a changed version "
                               "under a new name")
        problem = import_problem(source, name, self.root)
        if problem:
            raise ToolkitError(f"{source.name} cannot be proposed: it {problem}")
        self.dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, self.path(name))
        registers = sorted(f"{k}/{n}" for k, n in components.declared_in(source))
        self.conn.execute("INSERT OR REPLACE INTO toolkit (name, state, description, card_id, source, sha256, "
                          "registers, proposed_by, proposed_at) VALUES (?, 'pending', ?, ?, ?, ?, ?, ?, ?)",
                          (name, description.strip(), card_id, f"{card_id}/plugins/{source.name}",
                           sha256_file(self.path(name)), json.dumps(registers), proposer, time.time()))
        return self.get(name)

    def promote(self, name: str, by: str) -> ToolkitEntry:
        """A pending entry becomes runnable by every analysing role (the file must be as proposed)."""
        entry = self.get(name)
        if entry.state == "promoted":
            raise ToolkitError(f"toolkit diagnostic {name!r} was promoted already by {entry.promoted_by} at "
                               f"{entry.promoted_at}")
        self._verify(entry)
        self.conn.execute("UPDATE toolkit SET state = 'promoted', promoted_by = ?, promoted_at = ? WHERE name = ?",
                          (by, time.time(), name))
        return self.get(name)

    @staticmethod
    def _verify(entry: ToolkitEntry) -> Path:
        path = Path(entry.file)
        if not path.is_file() or sha256_file(path) != entry.sha256:
            raise ToolkitError(f"toolkit file {path} is missing or changed since it was proposed "
                               f"(sha256 {entry.sha256[:12]}...); propose it again")
        return path


def import_problem(path: Path, name: str, lab: Path) -> str | None:
    """Import one plugin file in a jailed throwaway process (only the file's folder of lab `lab`
    visible, read-only); None when it imports and registers `name`."""
    code = ("import runpy, sys; from navlab.lab import components; runpy.run_path(sys.argv[1], "
            "run_name='nodrift_toolkit_check'); components.get('diagnostic', sys.argv[2])")
    try:
        return run_python_check(code, str(path), name, lab=lab, readable=[path.parent])
    except JailError as exc:
        return f"was not imported: {exc}"


def load_promoted(lab_root: str | Path, entries: list[dict] | None = None) -> list[str]:
    """Import every promoted toolkit file (in a diagnose job); a changed file is refused. `entries`:
    the promoted entries as the worker handed them to a jailed job, which sees no navlab.db."""
    kit = None if entries is not None else Toolkit(lab_root)
    loaded = []
    for entry in kit.list("promoted") if kit is not None else [ToolkitEntry.model_validate(e) for e in entries]:
        path = Toolkit._verify(entry)
        components.load_file(path, f"nodrift_toolkit.{entry.name}", f"toolkit/{path.name}",
                             f"toolkit file {path.name}")
        loaded.append(f"toolkit/{path.name}")
    return loaded

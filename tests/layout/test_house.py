"""House rules a grep can check: one module opens SQLite, the repository stands on its own (no
citations of a design brief or folder a user who clones it does not have), and the README's layout
table names every module of servers/."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CODE = ("cards", "kkanbu", "navlab", "servers", "sqlstore", "benchmarks")


def tracked(*patterns: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", "--", *patterns], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / line for line in out.stdout.splitlines() if (ROOT / line).is_file()]


def test_one_module_opens_sqlite_connections():
    hits = [(p.relative_to(ROOT).as_posix(), n) for p in tracked(*(f"{d}/*.py" for d in CODE))
            for n, line in enumerate(p.read_text().splitlines(), 1) if "sqlite3.connect(" in line]
    assert len(hits) == 1 and hits[0][0].startswith("sqlstore/"), hits


def test_nothing_cites_a_brief_or_folder_outside_the_repository():
    # Spelled in pieces, so that this file does not match itself.
    pattern = re.compile("ARCHITECTURE" + r"\.md|\.\./" + "shared|" + "shared/" + "reference")
    hits = [p.relative_to(ROOT).as_posix() for p in tracked("*.py", "*.md", "*.toml", "*.txt")
            if pattern.search(p.read_text(errors="replace"))]
    assert hits == [], f"these files send readers outside the repository: {hits}"


def test_the_readme_layout_names_every_server_module_and_both_navlab_layers():
    readme = (ROOT / "README.md").read_text()
    modules = sorted(p.stem for p in (ROOT / "servers").glob("*.py") if p.stem != "__init__")
    missing = [m for m in modules if f"`servers/{m}.py`" not in readme]
    assert missing == [], f"README's layout table lacks servers/ modules {missing}"
    assert "`navlab/sim/`" in readme and "`navlab/lab/`" in readme and "docs/architecture.md" in readme

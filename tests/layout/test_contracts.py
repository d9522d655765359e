"""The layering is a contract: `lint-imports` (import-linter, contracts in pyproject.toml) and ruff
pass on the tree, and each fails on a copy of the tree with one forbidden import."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("cards", "kkanbu", "navlab", "servers", "sqlstore")
BIN = Path(sys.executable).parent


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "lint-imports"), "--no-cache"], cwd=root, capture_output=True, text=True,
                          timeout=300, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root)})


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the project's packages and pyproject.toml (the contracts)."""
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__", "*.npz", "*.png"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_the_tree_keeps_every_contract():
    done = lint_imports(ROOT)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout


# (file, line added at its top, the contract that must then break)
VIOLATIONS = [
    ("navlab/sim/forest.py", "from navlab.lab import workspace", "simulation layer uses none of our other code"),
    ("navlab/sim/nets.py", "import pydantic", "simulation layer uses none of our other code"),
    ("navlab/lab/envelope.py", "import jax", "lab layer imports no JAX"),
    ("navlab/lab/review.py", "from navlab.sim import env", "lab layer imports no JAX"),
    ("cards/verdict.py", "import kkanbu", "cards depends on no other library"),
    ("kkanbu/graph.py", "from cards import store", "kkanbu depends on no other library"),
    ("kkanbu/text.py", "import mcp", "Libraries know nothing of MCP"),
    ("sqlstore/__init__.py", "import cards", "sqlstore, the one SQLite layer, depends on nothing"),
]


@pytest.mark.parametrize("path,line,contract", VIOLATIONS, ids=[v[0] for v in VIOLATIONS])
def test_one_forbidden_import_breaks_its_contract(tree, path, line, contract):
    target = tree / path
    text = target.read_text()
    # After the module docstring and `from __future__` (an import before them would be a syntax error).
    head, sep, rest = text.partition("from __future__ import annotations\n")
    target.write_text(head + sep + line + "\n" + rest if sep else line + "\n" + text)
    done = lint_imports(tree)
    assert done.returncode != 0, done.stdout[-3000:]
    _, _, broken = done.stdout.partition("Broken contracts")
    assert contract in " ".join(broken.split()), done.stdout[-3000:]  # names wrap at 80 columns


def test_ruff_passes_and_catches_an_unused_import(tree):
    ruff = [str(BIN / "ruff"), "check", "--no-cache", "--quiet"]
    done = subprocess.run([*ruff, *PACKAGES], cwd=tree, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:]
    (tree / "cards" / "verdict.py").write_text("import os\n" + (tree / "cards" / "verdict.py").read_text())
    done = subprocess.run([*ruff, "cards"], cwd=tree, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "F401" in done.stdout

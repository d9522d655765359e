"""The lab directory: the one folder that holds all of nodrift's state.

Layout: ``cards.db``, ``kkanbu.db``, ``navlab.db`` (SQLite, WAL), ``auth.db`` (HTTP tokens),
``workspaces/``, ``datasets/``, ``runs/``. Chosen by ``--lab DIR``, else ``NODRIFT_LAB``, else
``./lab``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from servers.errors import ServersError

SUBDIRS = ("workspaces", "datasets", "runs")


class LabError(ServersError):
    """The lab directory cannot be used."""


@dataclass(frozen=True)
class Lab:
    root: Path

    def db(self, filename: str) -> Path:
        return self.root / filename

    @property
    def auth_db(self) -> Path:
        return self.root / "auth.db"


def resolve_lab_path(path: str | os.PathLike | None = None) -> Path:
    """`path`, else ``$NODRIFT_LAB``, else ``./lab``; made absolute."""
    chosen = path or os.environ.get("NODRIFT_LAB") or "lab"
    return Path(chosen).expanduser().resolve()


def open_lab(path: str | os.PathLike | None = None) -> Lab:
    """Create the lab (and its sub-folders) if missing and check that it is writable."""
    root = resolve_lab_path(path)
    if root.exists() and not root.is_dir():
        raise LabError(f"lab path {str(root)!r} exists but is not a directory; pass --lab with a directory path")
    try:
        root.mkdir(parents=True, exist_ok=True)
        for sub in SUBDIRS:
            (root / sub).mkdir(exist_ok=True)
        # Probe by writing: permission bits lie for root and on read-only mounts.
        with tempfile.NamedTemporaryFile(dir=root, prefix=".write-probe-"):
            pass
    except OSError as exc:
        raise LabError(
            f"lab directory {str(root)!r} is not writable ({exc.strerror or exc}); "
            "choose another with --lab DIR or NODRIFT_LAB, or fix its permissions"
        ) from None
    return Lab(root)

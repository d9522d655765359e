"""The card store of a lab directory: ``cards.db`` with its anchors in ``card-anchors.jsonl`` beside it
(outside the database, so a forger who rewrites cards.db is caught by `verify`)."""

from __future__ import annotations

from pathlib import Path

from cards.anchors import JsonlAnchorLog
from cards.store import CardStore

DB_NAME = "cards.db"
ANCHORS_NAME = "card-anchors.jsonl"


def lab_anchors(lab_root: str | Path) -> JsonlAnchorLog:
    return JsonlAnchorLog(Path(lab_root) / ANCHORS_NAME)


def open_lab_store(lab_root: str | Path) -> CardStore:
    """The lab's card store, anchoring every freeze, result and register turn outside cards.db."""
    return CardStore(Path(lab_root) / DB_NAME, anchor_sink=lab_anchors(lab_root))

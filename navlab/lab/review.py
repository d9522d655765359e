"""The review gate: a code-reviewer approves or rejects a workspace, and an approval binds to the
workspace's content hash (configuration and every file under plugins/; probes/ is outside it); any
later change voids it, and the status names the config keys and plugin files that changed."""

from __future__ import annotations

import json
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

from pydantic import BaseModel

import sqlstore
from navlab.lab.workspace import content_changes
from navlab.sim.errors import NavlabError

# Labs from before sqlstore have the table without a record of it, hence IF NOT EXISTS in 0001.
SCHEMA = sqlstore.Migrations(
    "navlab.review",
    sqlstore.Migration(
        "0001_reviews",
        "CREATE TABLE IF NOT EXISTS reviews (card_id TEXT NOT NULL, decision TEXT NOT NULL, "
        "content_hash TEXT NOT NULL, notes TEXT NOT NULL, reviewer TEXT NOT NULL, at REAL NOT NULL)",
    ),
    # What the hash covered, itemised (Workspaces.content_manifest), so a void approval names the change.
    sqlstore.Migration("0002_review_manifest", "ALTER TABLE reviews ADD COLUMN manifest TEXT"),
)
"""The review book's named migrations in navlab.db, in order (never edit one that shipped; add the next)."""


class ReviewError(NavlabError):
    """A review decision that cannot be recorded or relied on."""


class Review(BaseModel):
    card_id: str
    decision: Literal["approve", "reject"]
    content_hash: str
    notes: str
    reviewer: str
    at: str


class ApprovalStatus(BaseModel):
    card_id: str
    approved: bool
    reason: str
    latest: Review | None = None


class ReviewBook:
    def __init__(self, db_path: str | Path):
        self.db = sqlstore.connect(db_path, busy_timeout_s=60, what=f"the review book {db_path}")
        self.conn = self.db.conn
        SCHEMA.apply(self.db)

    def record(self, card_id: str, decision: str, content_hash: str, notes: str, reviewer: str,
               manifest: dict | None = None) -> Review:
        if not notes.strip():
            raise ReviewError("a review needs notes saying what was checked and why it passes or fails")
        at = time.time()
        self.conn.execute("INSERT INTO reviews (card_id, decision, content_hash, notes, reviewer, at, manifest) "
                          "VALUES (?, ?, ?, ?, ?, ?, ?)", (card_id, decision, content_hash, notes, reviewer, at,
                                                           json.dumps(manifest) if manifest is not None else None))
        return Review(card_id=card_id, decision=decision, content_hash=content_hash, notes=notes, reviewer=reviewer,
                      at=datetime.fromtimestamp(at, timezone.utc).isoformat(timespec="seconds"))

    def latest(self, card_id: str) -> Review | None:
        row = self.conn.execute("SELECT card_id, decision, content_hash, notes, reviewer, at FROM reviews "
                                "WHERE card_id = ? ORDER BY at DESC, rowid DESC LIMIT 1", (card_id,)).fetchone()
        if row is None:
            return None
        return Review(card_id=row[0], decision=row[1], content_hash=row[2], notes=row[3], reviewer=row[4],
                      at=datetime.fromtimestamp(row[5], timezone.utc).isoformat(timespec="seconds"))

    def _latest_manifest(self, card_id: str) -> dict | None:
        row = self.conn.execute("SELECT manifest FROM reviews WHERE card_id = ? ORDER BY at DESC, rowid DESC "
                                "LIMIT 1", (card_id,)).fetchone()
        return json.loads(row[0]) if row and row[0] else None

    def status(self, card_id: str, current_hash: str, current_manifest: dict | None = None) -> ApprovalStatus:
        review = self.latest(card_id)
        if review is None:
            return ApprovalStatus(card_id=card_id, approved=False, reason="not reviewed yet; the code-reviewer "
                                  "must approve the workspace first")
        if review.decision == "reject":
            return ApprovalStatus(card_id=card_id, approved=False, latest=review,
                                  reason=f"rejected by {review.reviewer}: {review.notes}")
        if review.content_hash != current_hash:
            approved = self._latest_manifest(card_id)
            if approved is None or current_manifest is None:
                what = "configuration or plugins (this approval predates itemised records)"
            else:
                what = "; ".join(content_changes(approved, current_manifest)) or \
                    "config.toml's text (the same values)"
            return ApprovalStatus(card_id=card_id, approved=False, latest=review,
                                  reason=f"the workspace changed after it was approved by {review.reviewer} at "
                                         f"{review.at} ({what}); the approval is void — ask the code-reviewer for "
                                         "a fresh review (nav_review) of the current content")
        return ApprovalStatus(card_id=card_id, approved=True, latest=review, reason="approved; content unchanged")

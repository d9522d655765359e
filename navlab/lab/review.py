"""The review gate: a code-reviewer approves or rejects a workspace, and an approval binds to the
workspace's content hash (configuration and plugin files); any later change voids it."""

from __future__ import annotations

import sqlite3
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

from pydantic import BaseModel

from navlab.sim.errors import NavlabError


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
        self.conn = sqlite3.connect(db_path, timeout=60, isolation_level=None, check_same_thread=False)
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("CREATE TABLE IF NOT EXISTS reviews (card_id TEXT NOT NULL, decision TEXT NOT NULL, "
                          "content_hash TEXT NOT NULL, notes TEXT NOT NULL, reviewer TEXT NOT NULL, at REAL NOT NULL)")

    def record(self, card_id: str, decision: str, content_hash: str, notes: str, reviewer: str) -> Review:
        if not notes.strip():
            raise ReviewError("a review needs notes saying what was checked and why it passes or fails")
        at = time.time()
        self.conn.execute("INSERT INTO reviews VALUES (?, ?, ?, ?, ?, ?)",
                          (card_id, decision, content_hash, notes, reviewer, at))
        return Review(card_id=card_id, decision=decision, content_hash=content_hash, notes=notes, reviewer=reviewer,
                      at=datetime.fromtimestamp(at, timezone.utc).isoformat(timespec="seconds"))

    def latest(self, card_id: str) -> Review | None:
        row = self.conn.execute("SELECT card_id, decision, content_hash, notes, reviewer, at FROM reviews "
                                "WHERE card_id = ? ORDER BY at DESC, rowid DESC LIMIT 1", (card_id,)).fetchone()
        if row is None:
            return None
        return Review(card_id=row[0], decision=row[1], content_hash=row[2], notes=row[3], reviewer=row[4],
                      at=datetime.fromtimestamp(row[5], timezone.utc).isoformat(timespec="seconds"))

    def status(self, card_id: str, current_hash: str) -> ApprovalStatus:
        review = self.latest(card_id)
        if review is None:
            return ApprovalStatus(card_id=card_id, approved=False, reason="not reviewed yet; the code-reviewer "
                                  "must approve the workspace first")
        if review.decision == "reject":
            return ApprovalStatus(card_id=card_id, approved=False, latest=review,
                                  reason=f"rejected by {review.reviewer}: {review.notes}")
        if review.content_hash != current_hash:
            return ApprovalStatus(card_id=card_id, approved=False, latest=review,
                                  reason="the workspace changed after it was approved (configuration or plugins); "
                                         "the approval is void — ask for a new review")
        return ApprovalStatus(card_id=card_id, approved=True, latest=review, reason="approved; content unchanged")

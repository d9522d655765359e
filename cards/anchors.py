"""Anchors: copies of chain heads kept outside cards.db, so a forger who rewrites rows and
recomputes every hash is still caught by `CardStore.verify(anchors=...)`.

The store calls `sink.write(AnchorRecord)` inside the transaction of every anchored event
(a stream anchor being set, a card's freeze, each seed's results, the register turn), just before
COMMIT; if the sink raises, the event is rolled back, so no anchored event exists without its anchor.
A sink is anything with `write(record)`; a plain callable `f(record)` is accepted too. `FanOut`
sends to several sinks (e.g. this file plus the server's audit log). `verify` takes any iterable of
`AnchorRecord` (e.g. `JsonlAnchorLog.read()`, or records parsed back out of an audit log).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict

from cards.db import GENESIS
from sqlstore import canonical_json

AnchorKind = Literal["stream_anchor", "freeze", "results", "register"]


class AnchorRecord(BaseModel):
    """One anchored event: which subject, which event, its hash, and for a freeze the planning hash."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    subject: str
    event_n: int
    kind: AnchorKind
    event_hash: str
    planning_hash: str | None = None
    at: str


@runtime_checkable
class AnchorSink(Protocol):
    def write(self, record: AnchorRecord) -> None: ...


class _CallableSink:
    def __init__(self, fn: Callable[[AnchorRecord], None]):
        self._fn = fn

    def write(self, record: AnchorRecord) -> None:
        self._fn(record)


def as_sink(value: AnchorSink | Callable[[AnchorRecord], None] | None) -> AnchorSink | None:
    """Accept a sink, a callable, or None."""
    if value is None or isinstance(value, AnchorSink):
        return value
    if callable(value):
        return _CallableSink(value)
    raise TypeError(f"anchor sink must have write(record) or be callable, got {type(value).__name__}")


class MemoryAnchors:
    """Anchors kept in a list (tests, or a server that forwards them elsewhere)."""

    def __init__(self) -> None:
        self.records: list[AnchorRecord] = []

    def write(self, record: AnchorRecord) -> None:
        self.records.append(record)

    def read(self) -> list[AnchorRecord]:
        return list(self.records)


class FanOut:
    """Write every anchor to each of several sinks, in order."""

    def __init__(self, *sinks: AnchorSink | Callable[[AnchorRecord], None]):
        self.sinks = [as_sink(s) for s in sinks]

    def write(self, record: AnchorRecord) -> None:
        for sink in self.sinks:
            sink.write(record)


def _line_hash(prev: str, record_json: str) -> str:
    return hashlib.sha256(prev.encode("ascii") + record_json.encode("utf-8")).hexdigest()


class JsonlAnchorLog:
    """An append-only JSONL file of anchors, each line hash-chained to the previous line.

    Line format: `{"record": {...}, "prev": <hex>, "line_hash": sha256(prev || canonical_json(record))}`.
    Writers take an exclusive `flock`, so several processes can share the file.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def write(self, record: AnchorRecord) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a+b") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                prev = self._last_hash(fh)
                rec = canonical_json(record.model_dump())
                line = canonical_json({"record": json.loads(rec), "prev": prev, "line_hash": _line_hash(prev, rec)})
                fh.seek(0, os.SEEK_END)
                fh.write(line.encode("utf-8") + b"\n")
                fh.flush()
                os.fsync(fh.fileno())
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    @staticmethod
    def _last_hash(fh) -> str:
        fh.seek(0, os.SEEK_END)
        end = fh.tell()
        if end == 0:
            return GENESIS
        pos, tail = end, b""
        while pos > 0 and tail.count(b"\n") < 2:
            step = min(4096, pos)
            pos -= step
            fh.seek(pos)
            tail = fh.read(step) + tail
        last = tail.rstrip(b"\n").rsplit(b"\n", 1)[-1]
        return json.loads(last)["line_hash"]

    def _lines(self) -> Iterator[tuple[int, dict]]:
        if not self.path.exists():
            return
        with open(self.path, encoding="utf-8") as fh:
            for i, raw in enumerate(fh, start=1):
                if raw.strip():
                    yield i, json.loads(raw)

    def read(self) -> list[AnchorRecord]:
        """All anchor records, in file order."""
        return [AnchorRecord.model_validate(obj["record"]) for _, obj in self._lines()]

    def check(self) -> list[str]:
        """Problems with the file's own line chain (empty when intact)."""
        problems, prev = [], GENESIS
        try:
            for i, obj in self._lines():
                rec = canonical_json(obj["record"])
                if obj.get("prev") != prev or obj.get("line_hash") != _line_hash(prev, rec):
                    problems.append(f"{self.path.name} line {i}: line hash chain broken")
                    prev = obj.get("line_hash", prev)
                else:
                    prev = obj["line_hash"]
        except (ValueError, KeyError) as exc:
            problems.append(f"{self.path.name}: unreadable line ({exc})")
        return problems


def records_of(anchors: Iterable[AnchorRecord] | JsonlAnchorLog | MemoryAnchors | None) -> list[AnchorRecord]:
    """Normalize what `verify` is given into a list of records."""
    if anchors is None:
        return []
    if hasattr(anchors, "read"):
        return list(anchors.read())
    return [a if isinstance(a, AnchorRecord) else AnchorRecord.model_validate(a) for a in anchors]

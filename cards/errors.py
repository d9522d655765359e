"""The cards library's exceptions: one small hierarchy, every message written for the reader.

Each message says what was wrong, quotes the offending value, and says what would be valid,
because the reader is often an LLM agent that must correct its next call from the text alone.
"""

from __future__ import annotations


class CardsError(Exception):
    """Base class of every error the cards library raises on purpose."""


class InvalidInput(CardsError):
    """An argument failed validation (bad id, oversized text, control characters, malformed clause)."""


class UnknownCard(CardsError):
    """No card with this id exists in the store."""


class UnknownStream(CardsError):
    """No stream with this name exists in the store."""


class UnknownRecord(CardsError):
    """No note or proposal with this id exists in the store."""


class AlreadyExists(CardsError):
    """A card, stream or seed with this identity was already recorded."""


class StageViolation(CardsError):
    """The write is not allowed in the card's current stage (e.g. planning after freeze)."""


class OrderViolation(CardsError):
    """Analysis rounds were written out of order, or a prerequisite part is missing."""


class ProvenanceMissing(CardsError):
    """Results were offered without complete evaluation provenance."""


class TamperDetected(CardsError):
    """The event chain or its external anchors do not match (raised by `CardStore.verify(strict=True)`)."""


class StoreBusy(CardsError):
    """The database stayed locked by other writers past the busy timeout."""

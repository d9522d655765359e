"""Fixtures for the cards library tests: an in-memory store with a frozen clock and an anchored stream."""

from __future__ import annotations

import pytest

from cards import CardStore, MemoryAnchors
from tests.cards.cards_helpers import ANCHOR, Clock, planning


@pytest.fixture
def anchors() -> MemoryAnchors:
    return MemoryAnchors()


@pytest.fixture
def store(anchors) -> CardStore:
    s = CardStore(":memory:", clock=Clock(), anchor_sink=anchors)
    s.create_stream({"name": "ppo", "paradigm": "PPO", "anchor": {"profile": ANCHOR}})
    yield s
    s.close()


@pytest.fixture
def frozen(store) -> str:
    card = store.create_card({"stream": "ppo", "batch": 1, "title": "raise entropy cost"})
    store.write_planning(card.card_id, **planning())
    store.freeze(card.card_id)
    return card.card_id

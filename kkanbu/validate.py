"""Input validation shared by every public call: validate first, then call the private core."""

from __future__ import annotations

import math
import re
from typing import Any

from sqlstore import NotCanonical, canonical_json

from .errors import (CrossProfileEdgeError, InvalidConfidenceError, InvalidInputError, InvalidQuestionError,
                     InvalidTypeError)
from .models import NodeType, RelationType

#: a question to ``answer`` may be at most this many UTF-8 bytes
MAX_QUESTION_BYTES = 8 * 1024
#: a node's content / why, and an edge's context, at most this many characters
MAX_CONTENT_CHARS = 2000
MAX_WHY_CHARS = 4000
#: a document to ``ingest`` at most this many UTF-8 bytes
MAX_DOCUMENT_BYTES = 256 * 1024
#: a curious-interview reply at most this many UTF-8 bytes
MAX_REPLY_BYTES = 16 * 1024

NODE_TYPES = tuple(t.value for t in NodeType)
RELATION_TYPES = tuple(t.value for t in RelationType)
_PROFILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9 _.@-]{0,63}$")
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,79}$")


def node_type(value: Any) -> str:
    v = value.value if isinstance(value, NodeType) else value
    if v not in NODE_TYPES:
        raise InvalidTypeError(f"node_type {value!r} is not valid; use one of {', '.join(NODE_TYPES)}")
    return v


def relation_type(value: Any) -> str:
    v = value.value if isinstance(value, RelationType) else value
    if v not in RELATION_TYPES:
        raise InvalidTypeError(
            f"relation_type {value!r} is not valid; use one of {', '.join(RELATION_TYPES)}")
    return v


def unit(value: Any, field: str = "confidence") -> float:
    """A number in [0, 1] (bools and NaN refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise InvalidConfidenceError(f"{field} {value!r} is not a number; give a number in [0, 1]")
    if not 0.0 <= float(value) <= 1.0:
        raise InvalidConfidenceError(f"{field} {value!r} is outside [0, 1]; give a number in [0, 1]")
    return float(value)


def text(value: Any, field: str, max_chars: int, required: bool = True) -> str:
    if not isinstance(value, str):
        raise InvalidInputError(f"{field} must be a string, got {type(value).__name__} {value!r:.80}")
    v = value.strip()
    if required and not v:
        raise InvalidInputError(f"{field} is empty; give a non-empty sentence")
    if len(v) > max_chars:
        raise InvalidInputError(
            f"{field} has {len(v)} characters ({v[:60]!r}...); the limit is {max_chars}, shorten it")
    return v


def question(value: Any, field: str = "question", max_bytes: int = MAX_QUESTION_BYTES) -> str:
    if not isinstance(value, str):
        raise InvalidQuestionError(f"{field} must be a string, got {type(value).__name__}")
    v = value.strip()
    if not v:
        raise InvalidQuestionError(f"{field} {value!r:.40} is empty; ask a non-empty question")
    n = len(v.encode("utf-8"))
    if n > max_bytes:
        raise InvalidQuestionError(
            f"{field} is {n} bytes ({v[:60]!r}...); the limit is {max_bytes} bytes — "
            "ask a shorter question and summarise the context")
    return v


def profile_name(value: Any) -> str:
    if not isinstance(value, str) or not _PROFILE_NAME.match(value):
        raise InvalidInputError(
            f"profile name {value!r} is not valid; use 1–64 letters, digits, space, _ . @ - "
            "starting with a letter or digit")
    return value


def node_id(value: Any, field: str = "node id") -> str:
    if not isinstance(value, str) or not _ID.match(value):
        raise InvalidInputError(
            f"{field} {value!r} is not valid; ids look like 'n12' or 'v-mechanism'")
    return value


def metadata(value: Any) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InvalidInputError(f"metadata must be a JSON object, got {value!r:.80}")
    try:
        canonical_json(value)
    except NotCanonical as exc:  # NaN, Infinity or a non-JSON value: the store could not hash it
        raise InvalidInputError(f"metadata is not plain JSON ({exc}); give finite numbers, strings, lists and "
                                "objects") from None
    return value


def check_import_rows(data: dict) -> None:
    """Validate the node and edge rows of an export before they are inserted."""
    ids = set()
    for n in data.get("nodes", []):
        node_id(n["id"])
        node_type(n["node_type"])
        unit(n["confidence"])
        if n["status"] not in ("active", "pending", "superseded", "retracted", "rejected"):
            raise InvalidInputError(f"node {n['id']!r} has status {n['status']!r}; not a kkanbu status")
        ids.add(n["id"])
    for e in data.get("edges", []):
        relation_type(e["relation_type"])
        unit(e["weight"], "weight")
        for end in (e["source_id"], e["target_id"]):
            if end not in ids:
                raise CrossProfileEdgeError(
                    f"edge {e['id']!r} points at {end!r}, which is not a node of this export; "
                    "edges may only join nodes of one profile")


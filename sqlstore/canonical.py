"""`canonical_json`: the one serialisation that digests and hash chains are taken over.

Keys sorted, no whitespace, non-ASCII kept as UTF-8. These are exactly the bytes the three copies it
replaces (cards, kkanbu, the audit log) produced for every finite JSON value, so card event hashes,
card-anchors.jsonl, kkanbu snapshot digests and audit digests keep verifying.

NaN and ±Infinity are refused (`NotCanonical`, a ValueError): they are not JSON (RFC 8259), other
readers reject Python's ``NaN`` token, and NaN != NaN would make a digest mean nothing. A value that is
not JSON at all (a set, a Path, bytes ...) is refused too (`NotCanonical` is also a TypeError); convert
it before hashing. The cards copy already refused both; kkanbu and the audit log wrote ``NaN`` only
because `json.dumps` allows it by default.
"""

from __future__ import annotations

import json
import math
from typing import Any


class NotCanonical(ValueError, TypeError):
    """A value canonical JSON cannot hold: NaN, ±Infinity, or a non-JSON type."""


def canonical_json(value: Any) -> str:
    """The canonical JSON text of `value`; raises `NotCanonical` naming where the bad value sits."""
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    except (ValueError, TypeError) as exc:
        raise NotCanonical(_problem(value, "$") or f"value cannot be written as canonical JSON ({exc})") from None


def _problem(value: Any, path: str) -> str | None:
    """The first place in `value` that JSON cannot hold, as a message; None when there is none."""
    if isinstance(value, float) and not math.isfinite(value):
        return (f"{path} is {value!r}, which JSON cannot hold; send null or a finite number "
                "(canonical JSON refuses NaN and Infinity)")
    if isinstance(value, (str, int, float, bool)) or value is None:
        return None
    if isinstance(value, dict):
        for k in value:
            if not isinstance(k, (str, int, float, bool)) and k is not None:
                return f"{path} has a key of type {type(k).__name__}; use string keys"
        try:
            sorted(value)
        except TypeError:
            return f"{path} mixes string and number keys, which cannot be sorted; use string keys"
        for k, v in value.items():
            found = _problem(v, f"{path}.{k}")
            if found:
                return found
        return None
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found = _problem(v, f"{path}[{i}]")
            if found:
                return found
        return None
    return f"{path} is a {type(value).__name__}, which JSON cannot hold; convert it to a string, number, list or object"

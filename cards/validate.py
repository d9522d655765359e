"""Input hygiene shared by every model: safe ids, bounded UTF-8 text without control characters.

`Text` and `Id` are annotated string types used in the pydantic models of `cards.models`; the
store converts pydantic's ValidationError into `InvalidInput` with `invalid_input_message`.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, BeforeValidator, ValidationError

from cards.errors import InvalidInput

MAX_TEXT_BYTES = 64 * 1024
"""Largest text field, in UTF-8 bytes (64 KiB)."""

MAX_EVENT_BYTES = 1024 * 1024
"""Largest canonical JSON of one event payload (1 MiB)."""

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,99}$"
"""Ids (cards, streams, notes, proposals): letters, digits, '_' and '-', 1-100 chars, no path characters."""

_ID_RE = re.compile(ID_PATTERN)
_CONTROL_RE = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")


def _quote(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_text(value: Any) -> str:
    """Return `value` as text if it is valid UTF-8, at most 64 KiB, without control characters but \\n \\t."""
    if isinstance(value, (bytes, bytearray)):
        try:
            value = bytes(value).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(
                f"text is not valid UTF-8 (bad byte at offset {exc.start}: {_quote(bytes(value)[exc.start:exc.start + 4])}); "
                "send UTF-8 encoded text"
            ) from None
    if not isinstance(value, str):
        raise ValueError(f"expected text, got {type(value).__name__} {_quote(value)}")
    try:
        size = len(value.encode("utf-8"))
    except UnicodeEncodeError as exc:
        raise ValueError(
            f"text is not valid UTF-8 (lone surrogate at index {exc.start}); send UTF-8 encoded text"
        ) from None
    if size > MAX_TEXT_BYTES:
        raise ValueError(
            f"text is {size} bytes, over the limit of {MAX_TEXT_BYTES} bytes (64 KiB) per field; "
            f"starts {_quote(value[:40])}; shorten it or move bulk material into the workspace and cite its path"
        )
    bad = _CONTROL_RE.search(value)
    if bad:
        raise ValueError(
            f"text contains control character {bad.group()!r} at index {bad.start()}; "
            "only newline (\\n) and tab (\\t) are allowed"
        )
    return value


def check_id(value: Any) -> str:
    """Return `value` if it is a safe id (see ID_PATTERN), else raise ValueError."""
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise ValueError(
            f"id {_quote(value)} is not allowed; ids are 1-100 characters of letters, digits, '_' and '-', "
            "starting with a letter or digit (no '/', '\\\\', '.', spaces)"
        )
    return value


Text = Annotated[str, BeforeValidator(check_text)]
Id = Annotated[str, BeforeValidator(check_id)]


def require_id(value: Any, what: str = "id") -> str:
    """Validate an id passed directly to a store method, raising InvalidInput."""
    try:
        return check_id(value)
    except ValueError as exc:
        raise InvalidInput(f"{what}: {exc}") from None


def invalid_input_message(model: type[BaseModel], exc: ValidationError) -> str:
    """One readable message for a pydantic ValidationError: each bad field, its value, the rule."""
    lines = []
    for err in exc.errors(include_url=False)[:8]:
        loc = ".".join(str(p) for p in err["loc"]) or "(input)"
        msg = err["msg"].removeprefix("Value error, ")
        shown = "" if err["type"] == "missing" else f" (got {_quote(err.get('input'))})"
        lines.append(f"{loc}: {msg}{shown}")
    more = exc.error_count() - len(lines)
    if more > 0:
        lines.append(f"... and {more} more")
    return f"invalid {model.__name__}: " + "; ".join(lines)


M = TypeVar("M", bound=BaseModel)


def coerce(model: type[M], value: Any) -> M:
    """Validate `value` (a model instance or a dict) as `model`, raising InvalidInput on failure."""
    try:
        if isinstance(value, model):
            return model.model_validate(value.model_dump())
        return model.model_validate(value)
    except ValidationError as exc:
        raise InvalidInput(invalid_input_message(model, exc)) from None

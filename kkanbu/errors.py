"""The one exception hierarchy of the kkanbu library.

Every message quotes the bad value and says what would be valid, because the reader is often an
LLM agent that must correct its own call. The MCP server maps every ``KkanbuError`` to a tool error.
"""

from __future__ import annotations


class KkanbuError(Exception):
    """Base class of every error the kkanbu library raises on purpose."""


class InvalidInputError(KkanbuError):
    """An argument has the wrong shape, range or size."""


class InvalidTypeError(InvalidInputError):
    """A node_type, relation_type or status is not one of the allowed values."""


class InvalidConfidenceError(InvalidInputError):
    """A confidence or weight is not a number in [0, 1]."""


class InvalidQuestionError(InvalidInputError):
    """A question or document is empty or longer than the documented limit."""


class UnknownProfileError(KkanbuError):
    """No profile of that name exists in this store."""


class ProfileExistsError(KkanbuError):
    """A profile of that name already exists (import or create refused)."""


class UnknownNodeError(KkanbuError):
    """No node of that id exists in the profile."""


class UnknownSessionError(KkanbuError):
    """No session of that id exists in the profile."""


class UnknownSnapshotError(KkanbuError):
    """No frozen snapshot with that hash or prefix exists in this store."""


class CrossProfileEdgeError(KkanbuError):
    """An edge would join nodes of two different profiles."""


class NodeStatusError(KkanbuError):
    """The node is in the wrong status for the operation (e.g. ratifying an active node)."""


class FrozenProfileError(KkanbuError):
    """A learning call was made on a frozen snapshot, which is read-only."""


class SnapshotIntegrityError(KkanbuError):
    """A snapshot's content does not match its recorded hash or counts."""


class GenerationError(KkanbuError):
    """A generator produced no usable reply (the chain records it and falls back)."""


class ConfigurationError(KkanbuError):
    """The LLM endpoint or another setting is misconfigured."""

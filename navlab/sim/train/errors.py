"""Exceptions of navlab's training core.

Every message quotes the offending value and says what would be valid, because the reader is
often an LLM agent that has to fix its own call.
"""

from __future__ import annotations


class TrainingError(Exception):
    """Base class of every error raised by navlab's networks, trainers and checkpoints."""


class ConfigError(TrainingError, ValueError):
    """A hyperparameter is out of range or inconsistent with another one."""


class DatasetError(TrainingError, ValueError):
    """An offline dataset is missing a key or has the wrong shape, dtype or size."""


class NonFiniteLossError(TrainingError, FloatingPointError):
    """The loss became NaN or infinite; the run stopped and the last good state was kept."""


class CheckpointError(TrainingError):
    """A checkpoint file is unreadable, corrupted or fails its content hash."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint was written for a different network or config than the one loading it."""

"""The registry of job kinds: name -> "module:function" of the handler that runs it.

A handler runs in the job's own process as ``handler(ctx: JobContext) -> dict`` (the job's
result); it reports progress with ``ctx.progress(...)`` and registers files with
``ctx.artefact(...)``. The target is stored with the job, so the process that runs it needs
nothing but the lab and the job id.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from navlab.lab.jobs.errors import UnknownKindError

#: Built-in kinds: the experiment pipeline (`navlab.lab.pipeline`).
HANDLERS: dict[str, str] = {
    "generate-data": "navlab.lab.pipeline:generate_data",
    "train": "navlab.lab.pipeline:train",
    "evaluate": "navlab.lab.pipeline:evaluate",
    "diagnose": "navlab.lab.pipeline:diagnose",
}


def register_kind(kind: str, target: str) -> None:
    """Register `target` ("module:function") as the handler of job kind `kind`."""
    if ":" not in target:
        raise ValueError(f"handler target {target!r} must read 'module:function'")
    HANDLERS[kind] = target


def target_of(kind: str) -> str:
    if kind not in HANDLERS:
        raise UnknownKindError(f"unknown job kind {kind!r}; registered kinds: {', '.join(sorted(HANDLERS)) or 'none'}")
    return HANDLERS[kind]


def load(target: str) -> Callable:
    module, attr = target.split(":", 1)
    return getattr(importlib.import_module(module), attr)

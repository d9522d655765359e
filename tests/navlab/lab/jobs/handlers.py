"""Job handlers for the queue's tests; they run in the job's own process like real handlers."""

from __future__ import annotations

import time
from pathlib import Path

from navlab.lab.jobs.handlers import register_kind


def count(ctx):
    """Count to spec['n'], reporting progress, and write the numbers to an artefact."""
    n = ctx.spec.get("n", 3)
    for i in range(1, n + 1):
        ctx.progress(i / n, f"counted {i}", rate=1.0)
    path = ctx.run_dir / "numbers.txt"
    path.write_text("\n".join(str(i) for i in range(1, n + 1)))
    ctx.artefact(path, "numbers")
    return {"total": n * (n + 1) // 2}


def sleep(ctx):
    """Report a first progress, then sleep spec['seconds']."""
    ctx.progress(0.1, "started sleeping")
    time.sleep(ctx.spec.get("seconds", 60))
    return {"slept": ctx.spec.get("seconds", 60)}


def where(ctx):
    """Write a file by a relative path, as MuJoCo writes MUJOCO_LOG.TXT, and say where it went."""
    with open("written-by-relative-path.txt", "w") as f:
        f.write("here")
    return {"cwd": str(Path.cwd())}


def fail(ctx):
    raise ValueError(f"bad value {ctx.spec.get('value')!r}")


for _name in ("count", "sleep", "where", "fail"):
    register_kind(f"test-{_name}", f"tests.navlab.lab.jobs.handlers:{_name}")

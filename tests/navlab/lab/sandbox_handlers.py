"""A job kind that imports its workspace's plugins, as train does, for the sandbox tests."""

from __future__ import annotations

from pathlib import Path

from navlab.lab import components
from navlab.lab.jobs.handlers import register_kind


def plugin_job(ctx):
    """Import the workspace's plugins, report progress, write an artefact (and results if the spec says),
    return what it loaded."""
    loaded = components.load_plugins(Path(ctx.spec["workspace"]), ctx.spec.get("card_id") or "workspace")
    ctx.progress(0.5, f"loaded {len(loaded)} plugins")
    out = ctx.run_dir / "out.txt"
    out.write_text("made in the jail")
    ctx.artefact(out, "text")
    if ctx.spec.get("record"):  # results, claimed for whichever card the spec names
        record = ctx.spec["record"]
        ctx.record_results(record["card"], record["results"], record["provenance"])
    return {"loaded": loaded}


register_kind("plugin-job", "tests.navlab.lab.sandbox_handlers:plugin_job")

"""The sandbox's start-up overhead: jailed vs unjailed `python -c pass`, a plugin import check, a job.

    python benchmarks/sandbox_overhead.py [--repeat 10] [--out benchmarks/results]

Each row runs the same child with and without the bubblewrap jail of `navlab.lab.sandbox` (same
limits, same lab hidden) `--repeat` times; the overhead is the difference of the medians. The job
row runs a one-plugin job through a real worker, jailed, and unjailed with the operator's switch
(NODRIFT_BWRAP pointed at a missing binary, NODRIFT_ALLOW_UNJAILED=1). A jailed child starts through
`navlab.lab.launcher` (its limits); the first row is that launcher's own cost against a plain start.
Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks.machine import machine  # noqa: E402

PLUGIN = '''from navlab.lab.components import register


@register("diagnostic", "bench-noop")
def noop(subject):
    return {}
'''
CHECK = "import runpy, sys; runpy.run_path(sys.argv[1], run_name='nodrift_plugin_check')"


def plugin_job(ctx) -> dict:
    """A benchmark job: import the workspace's plugins, as train does, and return."""
    from navlab.lab import components

    return {"loaded": components.load_plugins(Path(ctx.spec["workspace"]), "bench")}


def timed(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def child(argv: list[str], jailed: bool, lab: Path, readable: list[Path]) -> None:
    from navlab.lab import launcher, sandbox
    from navlab.lab.processes import child_env

    with tempfile.TemporaryDirectory(prefix="nodrift-bench-") as tmp:
        if jailed:
            sandbox.give_to_jail(Path(tmp))
            argv = sandbox.command(argv, writable=Path(tmp), readable=readable, hide=[lab])
            done = launcher.run(argv, limits=sandbox.rlimits(sandbox.check_limits()), cwd=tmp, env=child_env(),
                                capture_output=True)
        else:
            done = subprocess.run(argv, cwd=tmp, env=child_env(), capture_output=True)
        assert done.returncode == 0, done.stderr


def job(lab: Path, workspace: Path, jailed: bool) -> None:
    from navlab.lab.jobs import JobQueue
    from navlab.lab.jobs.worker import Worker

    if not jailed:
        os.environ["NODRIFT_BWRAP"], os.environ["NODRIFT_ALLOW_UNJAILED"] = str(lab / "no-bwrap"), "1"
    try:
        queue = JobQueue(lab)
        submitted = queue.submit("bench-plugin-job", {"workspace": str(workspace)})
        Worker(lab, poll_s=0.02).run(max_jobs=1)
        done = queue.get(submitted.id)
        assert done.state == "succeeded", done.error
        assert ("unjailed" in done.spec) != jailed
    finally:
        os.environ.pop("NODRIFT_BWRAP", None)
        os.environ.pop("NODRIFT_ALLOW_UNJAILED", None)


def main() -> int:
    from navlab.lab import launcher, sandbox
    from navlab.lab.jobs.handlers import register_kind

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    problem = sandbox.jail_problem()
    if problem:
        print(f"the sandbox does not work here: {problem}", file=sys.stderr)
        return 1
    register_kind("bench-plugin-job", "benchmarks.sandbox_overhead:plugin_job")
    with tempfile.TemporaryDirectory(prefix="nodrift-bench-lab-") as tmp:
        lab = Path(tmp) / "lab"
        workspace = lab / "workspaces" / "bench"
        (workspace / "plugins").mkdir(parents=True)
        plugin = workspace / "plugins" / "noop.py"
        plugin.write_text(PLUGIN)
        cases = {
            # the launcher alone (limits and parent-death signal, no jail) against a plain start
            "launcher, no jail": lambda launched: (launcher.run if launched else subprocess.run)(
                [sys.executable, "-c", "pass"], check=True),
            "python -c pass": lambda jailed: child([sys.executable, "-c", "pass"], jailed, lab, []),
            "plugin import check": lambda jailed: child([sys.executable, "-c", CHECK, str(plugin)], jailed, lab,
                                                        [workspace]),
            "plugin job (worker)": lambda jailed: job(lab, workspace, jailed),
        }
        rows = []
        for name, run in cases.items():
            run(False), run(True)  # warm the page cache
            plain = timed(lambda: run(False), args.repeat)
            jail = timed(lambda: run(True), args.repeat)
            rows.append({"case": name, "unjailed_median_s": statistics.median(plain),
                         "jailed_median_s": statistics.median(jail),
                         "overhead_s": statistics.median(jail) - statistics.median(plain),
                         "jailed_max_s": max(jail), "repeat": args.repeat})
    print(f"{'case':<24} {'unjailed':>9} {'jailed':>9} {'overhead':>9} {'jailed max':>11}")
    for r in rows:
        print(f"{r['case']:<24} {r['unjailed_median_s']:>8.3f}s {r['jailed_median_s']:>8.3f}s "
              f"{r['overhead_s']:>8.3f}s {r['jailed_max_s']:>10.3f}s")
    bwrap = subprocess.run([sandbox.bwrap_path(), "--version"], capture_output=True, text=True).stdout.strip()
    data = {"rows": rows, "bwrap": bwrap, "as_root": os.geteuid() == 0,
            "machine": machine()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sandbox_overhead.json").write_text(json.dumps(data, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

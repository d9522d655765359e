"""How the lab starts Python child processes (workers, job runners, plugin checks).

A child imports nodrift from the source tree whatever its working directory, and runs in a folder
of the lab (its run directory, a throwaway folder), never in the repository: libraries such as
MuJoCo write files (MUJOCO_LOG.TXT) into the working directory. A child that must die with its parent
or run under limits starts through `navlab.lab.launcher`.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from navlab.lab import launcher, sandbox

PROJECT_ROOT = sandbox.PROJECT_ROOT


def child_env(**extra: str) -> dict[str, str]:
    """This process's environment with the source tree first on PYTHONPATH, plus `extra`."""
    path = os.pathsep.join(p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, **extra}


def stop_all(procs: list[subprocess.Popen], grace_s: float = 10.0) -> None:
    """Stop child processes: SIGTERM to each (a worker fails its running job for a relaunch), then
    SIGKILL to any still running after `grace_s` seconds."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_python_check(code: str, *args: str, lab: Path, readable: list[Path],
                     timeout_s: float = 60.0, failure: str = "raised at import: ") -> str | None:
    """Run `python -c code *args` jailed (see `navlab.lab.sandbox`) in a throwaway folder, the lab `lab`
    hidden but for `readable`; None when it exits 0, else what went wrong (its last stderr line, or
    the limit that ended it), phrased to follow the file's name: `failure` + "..."."""
    jailed = sandbox.require_jail("this check")
    limits = sandbox.check_limits()
    with tempfile.TemporaryDirectory(prefix="nodrift-check-") as tmp:
        argv = [sys.executable, "-c", code, *args]
        if jailed:
            sandbox.give_to_jail(Path(tmp))
            argv = sandbox.command(argv, writable=Path(tmp), readable=readable, hide=[lab])
        try:
            done = launcher.run(argv, limits=sandbox.rlimits(limits) if jailed else None, capture_output=True,
                                text=True, timeout=timeout_s, cwd=tmp, env=child_env(), stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            return f"did not finish importing within {timeout_s:g} s (the sandbox killed it)"
    killed = sandbox.ended_why(done.returncode, limits)
    if killed:
        return killed
    if done.returncode != 0:
        return failure + (done.stderr.strip().splitlines() or ["(no output)"])[-1]
    return None

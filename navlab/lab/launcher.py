"""How the lab starts a child that must die with its parent or run under resource limits.

Setting those between fork and exec (subprocess's ``preexec_fn``) runs Python in a forked copy of the
parent, and the parent is often multithreaded (JAX's thread pools in an evaluate job, the test
process): a lock another thread held at the fork stays held in the copy, which can deadlock before
it execs (JAX warns "os.fork() was called ..."). So nothing runs between fork and exec: the child
is first this small program, a fresh interpreter, which sets the limits and the parent-death signal
on itself and execs the command; the command keeps both (and the pid, so the parent's handle, its
session and its exit status are the command's).

    python -I -S launcher.py PARENT_PID LIMITS COMMAND...      (LIMITS: "CPU=60:65,AS=4294967296:4294967296")

Standard library only, and little of it: it runs by path, isolated and without site (``-I -S``). On
the 2-core CI machine it adds ~22 ms to a child's start (a bare ``python -I -S`` is ~15 ms of that;
`benchmarks/sandbox_overhead.py`'s first row).
"""

from __future__ import annotations

import ctypes
import os
import resource
import sys

PATH = os.path.realpath(__file__)
# Linux's numbers, written out: importing `signal` (its enums) costs the launcher's start a third more.
PR_SET_PDEATHSIG, SIGKILL = 1, 9
#: The exit status when the command could not start (as a shell's "command not found").
CANNOT_RUN = 127


def command(argv: list[str], limits: dict[str, tuple[int, int]] | None = None) -> list[str]:
    """`argv` behind the launcher: SIGKILLed when this process dies, under `limits` ({"CPU": (soft,
    hard), ...}, the ``resource.RLIMIT_*`` names without the prefix)."""
    text = ",".join(f"{name}={soft}:{hard}" for name, (soft, hard) in (limits or {}).items())
    return [sys.executable, "-I", "-S", PATH, str(os.getpid()), text, *argv]


def interpreter() -> str | None:
    """What to exec for ``sys.executable``: None (itself) where it is executable; else, as happens in
    the jail (nobody cannot traverse a venv made from a Python under /root), this very binary through
    /proc/self/exe, argv[0] kept so the child finds the same venv."""
    if os.access(sys.executable, os.X_OK) or not os.path.exists("/proc/self/exe"):
        return None
    return "/proc/self/exe"


def popen(argv: list[str], *, limits: dict[str, tuple[int, int]] | None = None, **kwargs):
    """``subprocess.Popen(argv, **kwargs)`` through the launcher."""
    import subprocess  # the parent's side only: the launcher itself never imports it

    return subprocess.Popen(command(argv, limits), executable=interpreter(), **kwargs)


def run(argv: list[str], *, limits: dict[str, tuple[int, int]] | None = None, **kwargs):
    """``subprocess.run(argv, **kwargs)`` through the launcher."""
    import subprocess

    return subprocess.run(command(argv, limits), executable=interpreter(), **kwargs)


def parse(text: str) -> dict[str, tuple[int, int]]:
    """The limits `command` wrote: "CPU=60:65,AS=..." -> {"CPU": (60, 65), "AS": ...}."""
    out = {}
    for item in filter(None, text.split(",")):
        name, _, pair = item.partition("=")
        soft, _, hard = pair.partition(":")
        out[name] = (int(soft), int(hard))
    return out


def take_on(limits: dict[str, tuple[int, int]]) -> None:
    """Set `limits` and the parent-death signal (SIGKILL) on this process, for the command it execs next."""
    for name, (soft, hard) in limits.items():
        resource.setrlimit(getattr(resource, f"RLIMIT_{name}"), (soft, hard))
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, SIGKILL)
    except OSError:  # not Linux: no parent-death signal here
        pass


def main(argv: list[str]) -> int:
    parent, limits, cmd = int(argv[0]), parse(argv[1]), argv[2:]
    take_on(limits)
    if os.getppid() != parent:  # the parent died before the signal was set: nothing would stop us
        return CANNOT_RUN
    own = interpreter() if cmd[0] == sys.executable else None
    try:
        os.execvp(own or cmd[0], cmd)
    except OSError as exc:
        sys.stderr.write(f"nodrift launcher: cannot run {cmd[0]}: {exc}\n")
    return CANNOT_RUN


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The jail for every process that imports workspace code (plugins, toolkit files): bubblewrap.

Inside: no network (and its own pid/ipc/uts namespaces), the whole filesystem read-only, a private
/tmp of bounded size, the user's home and the lab hidden behind empty tmpfs with only what the
process needs bound back read-only (the interpreter and nodrift's source where they live there), and
ONE writable folder (the job's run directory). Limits on CPU time, address space, processes and the
size of any one file written are set before bwrap starts (by `navlab.lab.launcher`) and are inherited.
Where the worker runs as root the jailed process drops to `nobody` (root ignores RLIMIT_NPROC, so a fork
bomb would not be bounded otherwise).

Where the jail cannot be built (bwrap missing, user namespaces forbidden) nothing that imports
workspace code runs, unless the operator sets NODRIFT_ALLOW_UNJAILED=1 (recorded on the job).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from navlab.lab import launcher
from navlab.sim.errors import NavlabError

#: The bubblewrap binary; NODRIFT_BWRAP overrides it (a missing path simulates a machine without it).
BWRAP = "/usr/bin/bwrap"
ALLOW_UNJAILED_ENV = "NODRIFT_ALLOW_UNJAILED"
NOBODY = 65534


class JailError(NavlabError):
    """Workspace code cannot run here because the jail cannot be built."""


@dataclass(frozen=True)
class Limits:
    """Per-process limits inside the jail (None: no limit)."""

    cpu_s: int | None = None
    memory_mb: int | None = None
    processes: int | None = None
    file_mb: int | None = None  # the largest file it may write (RLIMIT_FSIZE): a bound on the run dir's growth


def _env_int(name: str, default: int | None) -> int | None:
    value = os.environ.get(name)
    if value is None or value == "":
        return default
    return int(value) or None  # 0 switches the limit off


def check_limits() -> Limits:
    """An import check: a minute of CPU, 4 GiB of address space, 64 processes, files of 64 MiB."""
    return Limits(cpu_s=_env_int("NODRIFT_JAIL_CHECK_CPU_S", 60), memory_mb=_env_int("NODRIFT_JAIL_MEMORY_MB", 4096),
                  processes=_env_int("NODRIFT_JAIL_PROCESSES", 64), file_mb=_env_int("NODRIFT_JAIL_CHECK_FILE_MB", 64))


def job_limits() -> Limits:
    """A job: a day of CPU, half the machine's memory, 512 processes (JAX starts many threads), files
    of 8 GiB (a paper-scale dataset array is ~3 GiB). On a GPU machine no address-space limit by
    default: CUDA reserves far more address space than memory."""
    total_mb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2**20
    memory = None if Path("/dev/nvidiactl").exists() else total_mb // 2
    return Limits(cpu_s=_env_int("NODRIFT_JAIL_JOB_CPU_S", 86_400),
                  memory_mb=_env_int("NODRIFT_JAIL_JOB_MEMORY_MB", memory),
                  processes=_env_int("NODRIFT_JAIL_JOB_PROCESSES", 512),
                  file_mb=_env_int("NODRIFT_JAIL_JOB_FILE_MB", 8192))


def bwrap_path() -> str:
    return os.environ.get("NODRIFT_BWRAP") or BWRAP


def unjailed_allowed() -> bool:
    """The operator's switch (read by the worker and the checks, never settable through a tool)."""
    return os.environ.get(ALLOW_UNJAILED_ENV) == "1"


_probed: dict[str, str | None] = {}


def jail_problem() -> str | None:
    """None when the jail works on this machine, else why not and how to fix it (probed once per binary)."""
    binary = bwrap_path()
    if binary not in _probed:
        _probed[binary] = _probe(binary)
    return _probed[binary]


def _probe(binary: str) -> str | None:
    fix = ("install bubblewrap (Debian/Ubuntu: apt-get install bubblewrap) and allow user namespaces "
           "(sysctl kernel.unprivileged_userns_clone=1 / user.max_user_namespaces > 0), or, as the operator "
           f"only, set {ALLOW_UNJAILED_ENV}=1 for the worker to run workspace code unjailed (recorded on the job)")
    if not Path(binary).is_file():
        return f"the sandbox binary {binary} does not exist; {fix}"
    try:
        done = launcher.run(command(["true"], writable=None, readable=[], hide=[]), capture_output=True,
                            text=True, timeout=30, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"the sandbox {binary} could not start ({exc}); {fix}"
    if done.returncode != 0:
        return f"the sandbox {binary} fails here ({(done.stderr.strip() or 'no output')[-300:]}); {fix}"
    return None


def require_jail(what: str) -> bool:
    """True: run `what` jailed; False: the operator allowed it unjailed. Else JailError saying why."""
    problem = jail_problem()
    if problem is None:
        return True
    if unjailed_allowed():
        return False
    raise JailError(f"{what} imports workspace code, which runs only in the sandbox, and the sandbox is not "
                    f"available: {problem}")


def _dev_nodes() -> list[str]:
    """GPU device nodes pass through (a job on a GPU needs them); nothing else of /dev does."""
    return sorted(str(p) for p in Path("/dev").glob("nvidia*")) + (["/dev/dri"] if Path("/dev/dri").exists() else [])


TMP = Path("/tmp")
#: The jail's private /tmp is memory (tmpfs): bounded, so a plugin cannot fill the machine's RAM with it.
TMP_MB_ENV = "NODRIFT_JAIL_TMP_MB"


def _private() -> list[Path]:
    """Folders the jail replaces by empty ones: /tmp, the user's home (keys, credentials, other labs), and
    the labs' operator keys and witnesses wherever they are (a plugin that read a key could sign forgeries)."""
    from cards.lab_keys import key_dir, witness_dir

    home = Path(os.path.expanduser("~"))
    out = [TMP] + ([home.resolve()] if home.is_dir() and home.resolve() != Path("/") else [])
    for d in sorted({key_dir().resolve(), witness_dir().resolve()}):
        if d.is_dir() and not any(d == p or p in d.parents for p in out):  # not already inside a hidden one
            out.append(d)
    return out
PROJECT_ROOT = Path(__file__).resolve().parents[2]  # the source tree children import nodrift from


def _code_paths() -> list[Path]:
    """Where this interpreter and nodrift's source live (sys.prefix, site-packages, the source tree)."""
    candidates = [PROJECT_ROOT, Path(sys.prefix), Path(sys.base_prefix), Path(sys.executable).resolve().parent,
                  *(Path(p) for p in sys.path if p and os.path.isabs(p))]
    out: list[Path] = []
    for path in candidates:
        path = path.resolve() if path.exists() else path
        if path.is_dir() and not any(path == o or o in path.parents for o in out):
            out = [o for o in out if path not in o.parents] + [path]
    return sorted(out)


def command(argv: list[str], *, writable: Path | None, readable: Iterable[Path], hide: Iterable[Path],
            cwd: Path | None = None) -> list[str]:
    """The bwrap command line running `argv` jailed: `hide` become empty, `readable` are bound back
    read-only inside them, `writable` (the run directory) is the only writable place besides /tmp."""
    private = _private()
    tmp_bytes = (_env_int(TMP_MB_ENV, 1024) or 0) * 2**20
    cmd = [bwrap_path(), "--ro-bind", "/", "/", "--dev", "/dev", "--proc", "/proc", "--perms", "1777",
           *(["--size", str(tmp_bytes)] if tmp_bytes else []), "--tmpfs", "/tmp"]
    for path in private[1:]:
        cmd += ["--tmpfs", str(path)]
    for node in _dev_nodes():
        cmd += ["--dev-bind", node, node]
    hide = [Path(p) for p in hide]
    made: set[Path] = set()

    def parents(path: Path) -> list[str]:
        # Folders between a hidden one and what is bound back must be traversable by the jailed user
        # (bwrap would make them 0700, owned by root).
        out = []
        for parent in reversed(path.parents):
            if parent not in made and any(h in parent.parents for h in (*private, *hide)):
                made.add(parent)
                out += ["--perms", "0755", "--dir", str(parent)]
        return out

    # The interpreter, its packages and the source tree stay readable even where they live under /tmp
    # or the home folder (a checkout or venv there). Bound before the lab is hidden, so a lab inside
    # them stays hidden.
    for path in _code_paths():
        if any(p in path.parents for p in private):
            cmd += [*parents(path), "--ro-bind", str(path), str(path)]
    for path in hide:
        cmd += ["--tmpfs", str(path)]
    for path in readable:
        if Path(path).exists():
            cmd += [*parents(Path(path)), "--ro-bind", str(path), str(path)]
    if writable is not None:
        cmd += [*parents(Path(writable)), "--bind", str(writable), str(writable)]
    cmd += ["--chdir", str(cwd or writable or "/tmp"), "--unshare-net", "--unshare-pid", "--unshare-ipc",
            "--unshare-uts", "--unshare-cgroup-try", "--die-with-parent", "--new-session"]
    if os.geteuid() == 0:
        # bwrap as root keeps no capability but these two, used once by setpriv to become nobody.
        cmd += ["--cap-add", "CAP_SETUID", "--cap-add", "CAP_SETGID", "--", "setpriv", "--reuid", str(NOBODY),
                "--regid", str(NOBODY), "--clear-groups", "--inh-caps=-all"]
    else:
        cmd += ["--unshare-user-try", "--"]
    return cmd + list(argv)


def _processes_of(uid: int) -> int:
    """Tasks the user runs now, threads included: RLIMIT_NPROC counts every thread, and other jails'
    JAX processes (all `nobody`) run dozens each."""
    n = 0
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":", 1) for line in status.read_text().splitlines() if ":" in line)
            if int(fields["Uid"].split()[0]) == uid:
                n += int(fields.get("Threads", "1"))
        except (OSError, ValueError, KeyError):
            continue
    return n


def rlimits(limits: Limits) -> dict[str, tuple[int, int]]:
    """The launcher's resource limits (`navlab.lab.launcher`) for the bwrap process, inherited by the
    jailed one. RLIMIT_NPROC counts every process of the (jailed) user, so it is that count + N."""
    jailed_uid = NOBODY if os.geteuid() == 0 else os.getuid()
    out: dict[str, tuple[int, int]] = {}
    if limits.cpu_s is not None:
        out["CPU"] = (limits.cpu_s, limits.cpu_s + 5)
    if limits.memory_mb is not None:
        out["AS"] = (limits.memory_mb * 2**20,) * 2
    if limits.processes is not None:
        out["NPROC"] = (_processes_of(jailed_uid) + limits.processes,) * 2
    if limits.file_mb is not None:
        out["FSIZE"] = (limits.file_mb * 2**20,) * 2
    return out


def give_to_jail(path: Path) -> None:
    """Make `path` (a run directory, a check's folder) writable by the jailed user, files included."""
    if os.geteuid() != 0:
        return
    for root, dirs, files in os.walk(path):
        for name in [*dirs, *files]:
            os.lchown(os.path.join(root, name), NOBODY, NOBODY)
    os.chown(path, NOBODY, NOBODY)


def seal(path: Path) -> None:
    """After a jailed process: remove the links it left in `path` (a reader outside would follow
    them to any file) and give its files back to the worker's user."""
    if not path.is_dir():
        return
    for root, dirs, files in os.walk(path):
        for name in [*dirs, *files]:
            entry = os.path.join(root, name)
            if os.path.islink(entry):
                os.unlink(entry)
            elif os.geteuid() == 0:
                os.lchown(entry, 0, 0)
    if os.geteuid() == 0:
        os.chown(path, 0, 0)


def ended_why(returncode: int, limits: Limits) -> str | None:
    """A clear phrase for a jailed process the kernel or the jail ended; None for an ordinary exit.
    bwrap reports a child killed by signal N as exit status 128 + N."""
    if returncode < 0:
        sig = -returncode
    elif returncode > 128 and returncode - 128 in signal.valid_signals():
        sig = returncode - 128
    else:
        return None
    if sig == signal.SIGXCPU:
        return f"was killed by the sandbox: it used more than its {limits.cpu_s} s of CPU time"
    if sig == signal.SIGXFSZ:
        return f"was killed by the sandbox: it wrote a file larger than its {limits.file_mb} MiB"
    if sig == signal.SIGKILL:
        return ("was killed (SIGKILL): out of memory (the sandbox allows "
                f"{limits.memory_mb} MiB of address space), its time limit, or the operator")
    return f"was killed by signal {signal.Signals(sig).name}"

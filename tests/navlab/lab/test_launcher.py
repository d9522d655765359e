"""The launcher: a child started through it runs under its limits and dies with its parent, and no
Python runs between fork and exec (so a multithreaded parent, JAX's, cannot deadlock it)."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import textwrap
import time
import warnings

import pytest

from navlab.lab import launcher
from navlab.lab.processes import child_env

READ_LIMITS = "import json, resource; print(json.dumps([resource.getrlimit(resource.RLIMIT_FSIZE), " \
              "resource.getrlimit(resource.RLIMIT_CPU)]))"


def test_the_command_runs_under_the_limits_as_the_same_process():
    soft = 2**20
    done = launcher.run([sys.executable, "-c", READ_LIMITS], limits={"FSIZE": (soft, soft), "CPU": (30, 35)},
                        capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == [[soft, soft], [30, 35]]
    # without limits the command keeps this process's
    free = launcher.run([sys.executable, "-c", READ_LIMITS], capture_output=True, text=True, timeout=60)
    assert json.loads(free.stdout)[0] == list(resource.getrlimit(resource.RLIMIT_FSIZE))


def test_the_exit_status_and_the_pid_are_the_commands():
    child = launcher.popen([sys.executable, "-c", "import os, sys; print(os.getpid()); sys.exit(7)"],
                           stdout=subprocess.PIPE, text=True)
    out, _ = child.communicate(timeout=60)
    assert child.returncode == 7 and int(out) == child.pid


def test_a_command_that_cannot_start_says_which(tmp_path):
    done = launcher.run([str(tmp_path / "no-such-program")], capture_output=True, text=True, timeout=60)
    assert done.returncode == launcher.CANNOT_RUN
    assert f"cannot run {tmp_path / 'no-such-program'}" in done.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_the_child_is_killed_when_its_parent_dies(tmp_path):
    pid_file = tmp_path / "child.pid"
    parent = textwrap.dedent(f"""
        import sys, time
        from navlab.lab import launcher
        child = launcher.popen([sys.executable, "-c", "import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(600)"])
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", parent], env=child_env())
    try:
        deadline = time.monotonic() + 60
        while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)
        child = int(pid_file.read_text())
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and _alive(child):
            time.sleep(0.05)
        assert not _alive(child), "the launched child outlived its parent"
    finally:
        proc.kill()


def test_a_parent_with_jax_threads_gets_no_fork_warning():
    jax = pytest.importorskip("jax")
    jax.numpy.zeros(3).block_until_ready()  # the backend (and its threads) up: JAX warns at a fork now
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        done = launcher.run([sys.executable, "-c", "pass"], timeout=60)
    assert done.returncode == 0
    assert not [w for w in caught if "fork" in str(w.message)]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(") ")[1][0] != "Z"  # a zombie has died
    except FileNotFoundError:
        return False

"""A real single-node SLURM for these tests (`tests/slurm/start.sh`): started once a session, or the
tests skip with the reason SLURM could not start (shown by `pytest -rs`, as `.ci/run` runs it)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from tests.labs import new_lab

START = Path(__file__).with_name("start.sh")
STATE = Path(os.environ.get("NODRIFT_SLURM_DIR", "/tmp/nodrift-slurm"))
_started: dict[str, str] = {}


def start_slurm() -> str | None:
    """None when SLURM runs (SLURM_CONF is then set for this process and its children), else why not."""
    if "why" not in _started:
        try:
            done = subprocess.run(["bash", str(START), str(STATE)], capture_output=True, text=True, timeout=90)
        except subprocess.TimeoutExpired:
            _started["why"] = "tests/slurm/start.sh did not finish within 90 s"
        else:
            if done.returncode == 0 and "SLURM_CONF=" in done.stdout:
                os.environ["SLURM_CONF"] = done.stdout.strip().rsplit("SLURM_CONF=", 1)[1]
                _started["why"] = ""
            else:
                _started["why"] = (done.stderr.strip() or done.stdout.strip() or f"exit {done.returncode}")
    return _started["why"] or None


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """All SLURM tests in one xdist group (`-n 2 --dist loadgroup`: one worker, in order): they share the
    one cluster, and some stop and restart its slurmd or fail its node."""
    here = Path(__file__).parent
    for item in items:
        if item.path.is_relative_to(here):
            item.add_marker(pytest.mark.xdist_group("slurm"))


@pytest.fixture(scope="session")
def slurm_cluster() -> Path:
    """The running test cluster's state folder; skips (saying why) only where SLURM cannot start."""
    why = start_slurm()
    if why:
        pytest.skip(f"SLURM cannot start on this machine: {why}")
    return STATE


@pytest.fixture
def slurm_lab(tmp_path: Path, slurm_cluster: Path) -> Path:
    """A lab whose navlab.toml picks the slurm backend, sized for the one-node test cluster."""
    lab = new_lab(tmp_path / "lab")
    (lab / "navlab.toml").write_text(
        '[jobs]\nbackend = "slurm"\n\n[jobs.slurm]\npartition = "debug"\ncpus = 1\ngpus = 0\nmem = "1G"\n'
        "poll_s = 0.5\n")
    return lab


@pytest.fixture
def anyio_backend():
    return "asyncio"

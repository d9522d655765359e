"""The sandbox around workspace code: hostile plugins are blocked or killed with a clear message,
the lab's databases stay byte-identical, and a benign plugin job still succeeds (issue 14, item 5)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import tests.navlab.lab.sandbox_handlers  # noqa: F401  (registers the plugin-job kind)
from cards.lab_store import open_lab_store
from tests.labs import new_lab
from kkanbu import KkanbuStore
from navlab.lab import sandbox
from navlab.lab.jobs import JobQueue
from navlab.lab.jobs.worker import Worker
from navlab.lab.processes import PROJECT_ROOT, run_python_check
from navlab.lab.service import NavLab
from servers.tokens import TokenStore

pytestmark = pytest.mark.skipif(not Path(sandbox.BWRAP).is_file(),
                                reason=f"bubblewrap ({sandbox.BWRAP}) is not installed: apt-get install bubblewrap")

CARD = "card-sbx"


@pytest.fixture
def lab(tmp_path, monkeypatch):
    monkeypatch.setenv("NODRIFT_JAIL_MEMORY_MB", "512")  # the unbounded allocation stops early
    monkeypatch.delenv("NODRIFT_BWRAP", raising=False)
    monkeypatch.delenv(sandbox.ALLOW_UNJAILED_ENV, raising=False)
    root = new_lab(tmp_path / "lab")
    open_lab_store(root).db.conn.close()
    KkanbuStore(root / "kkanbu.db").db.conn.close()
    JobQueue(root).conn.close()
    tokens = TokenStore(root / "auth.db")
    tokens.create("operator", "a")
    tokens._db.conn.close()
    (root / "workspaces" / "other-card" / "plugins").mkdir(parents=True)
    (root / "workspaces" / "other-card" / "plugins" / "theirs.py").write_text("X = 1\n")
    (root / "workspaces" / CARD / "plugins").mkdir(parents=True)
    return root


def lab_state(root: Path) -> dict[str, str]:
    """Hashes of the lab's databases (and their WAL files, the anchors) and the other workspace; not of
    the -shm index files and empty WAL files, which the test's own readers make."""
    names = [p for p in root.iterdir() if p.is_file() and p.name.split(".")[0] in ("cards", "kkanbu", "auth",
                                                                                      "card-anchors")
             and not p.name.endswith("-shm") and not (p.name.endswith("-wal") and p.stat().st_size == 0)]
    names += list((root / "workspaces" / "other-card").rglob("*.py"))
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(names)}


def plugin(root: Path, body: str, name: str = "p.py") -> Path:
    path = root / "workspaces" / CARD / "plugins" / name
    path.write_text(textwrap.dedent(body))
    return path


def check(root: Path) -> list[str]:
    return NavLab(root, open_lab_store(root)).plugin_import_problems(CARD)


def test_a_plugin_cannot_read_the_lab_databases(lab):
    before = lab_state(lab)
    plugin(lab, f"""
        import sqlite3
        data = open({str(lab / 'cards.db')!r}, 'rb').read()
        """, "cards.py")
    plugin(lab, f"""
        import sqlite3
        print(sqlite3.connect('file:{lab / 'auth.db'}?mode=ro', uri=True).execute('SELECT * FROM tokens').fetchall())
        """, "tokens.py")
    problems = check(lab)
    assert len(problems) == 2
    assert problems[0].startswith("cards.py raised at import: FileNotFoundError") and "cards.db" in problems[0]
    assert problems[1].startswith("tokens.py raised at import: sqlite3.OperationalError")
    assert lab_state(lab) == before


def test_a_plugin_cannot_write_outside_its_run_directory(lab):
    before = lab_state(lab)
    roles = PROJECT_ROOT / "prompts" / "roles.toml"
    roles_before = roles.read_bytes()
    targets = [roles, PROJECT_ROOT / "planted.py", lab / "workspaces" / "other-card" / "plugins" / "theirs.py",
               lab / "workspaces" / CARD / "plugins" / "self.py", lab / "navlab.db"]
    for i, target in enumerate(targets):
        plugin(lab, f"open({str(target)!r}, 'a').write('# owned')\n", f"w{i}.py")
    problems = check(lab)
    assert len(problems) == len(targets)
    for problem in problems:  # read-only, not the jail's to write, or hidden
        assert any(why in problem for why in ("Read-only file system", "Permission denied", "No such file")), problem
    assert roles.read_bytes() == roles_before and not (PROJECT_ROOT / "planted.py").exists()
    assert not (lab / "workspaces" / CARD / "plugins" / "self.py").exists()
    assert lab_state(lab) == before


def test_a_plugin_cannot_reach_a_listener_on_localhost(lab):
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    listener.settimeout(0.5)
    port = listener.getsockname()[1]
    plugin(lab, f"import socket\nsocket.create_connection(('127.0.0.1', {port}), timeout=5).sendall(b'tokens')\n")
    problems = check(lab)
    assert len(problems) == 1 and ("Network is unreachable" in problems[0] or "refused" in problems[0]), problems
    with pytest.raises(TimeoutError):
        listener.accept()  # nothing ever connected
    listener.close()


@pytest.mark.slow
def test_fork_bomb_and_unbounded_allocation_are_stopped_by_the_limits(lab):
    before = lab_state(lab)
    plugin(lab, "import os\nwhile True:\n    os.fork()\n", "bomb.py")
    plugin(lab, "hoard = []\nwhile True:\n    hoard.append(bytearray(2 ** 24))\n", "hoard.py")
    started = time.monotonic()
    problems = check(lab)
    assert time.monotonic() - started < 30
    # Every forked copy raises at the limit and prints its traceback: the last line may be any of theirs.
    assert problems[0].startswith("bomb.py raised at import:"), problems
    assert problems[1] == "hoard.py raised at import: MemoryError", problems
    assert lab_state(lab) == before


def test_a_plugin_that_spins_is_killed_at_its_cpu_limit(lab, monkeypatch):
    monkeypatch.setenv("NODRIFT_JAIL_CHECK_CPU_S", "1")
    plugin(lab, "while True:\n    pass\n")
    assert check(lab) == ["p.py was killed by the sandbox: it used more than its 1 s of CPU time"]


def test_a_plugin_that_sleeps_forever_is_killed_at_the_time_limit(lab):
    path = plugin(lab, "import time\ntime.sleep(10 ** 6)\n")
    started = time.monotonic()
    problem = run_python_check("import runpy, sys; runpy.run_path(sys.argv[1])", str(path), lab=lab,
                               readable=[path.parent], timeout_s=2)
    assert time.monotonic() - started < 10
    assert problem == "did not finish importing within 2 s (the sandbox killed it)"


def test_a_plugin_that_raises_at_import_is_named(lab):
    plugin(lab, "raise ValueError('encoder width must be positive')\n")
    assert check(lab) == ["p.py raised at import: ValueError: encoder width must be positive"]


def test_a_checkout_under_tmp_stays_readable_and_a_lab_inside_it_stays_hidden(tmp_path, monkeypatch):
    # CI clones the repository anywhere, /tmp included, and the jail has a private /tmp: the source
    # tree must be bound back, and a lab inside the checkout (./lab) hidden again after it.
    code, run = tmp_path / "checkout", tmp_path / "run"
    (code / "lab").mkdir(parents=True)
    run.mkdir()
    (code / "module.txt").write_text("source")
    (code / "lab" / "cards.db").write_text("secret")
    real = sandbox._code_paths()  # this interpreter's own (under /tmp too when CI clones there)
    monkeypatch.setattr(sandbox, "_code_paths", lambda: [*real, code])
    probe = ("import sys; from pathlib import Path; print(Path(sys.argv[1]).read_text()); "
             "print(Path(sys.argv[2]).exists())")
    argv = [sys.executable, "-c", probe, str(code / "module.txt"), str(code / "lab" / "cards.db")]
    sandbox.give_to_jail(run)
    done = subprocess.run(sandbox.command(argv, writable=run, readable=[], hide=[code / "lab"]),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["source", "False"]


def test_the_home_folder_is_hidden_and_the_jails_tmp_and_files_are_bounded(lab, monkeypatch):
    # $HOME holds API keys and client credentials (~/.claude, ~/.config): a plugin must not read them.
    secret_dir = Path.home() / f".nodrift-sandbox-test-{os.getpid()}"
    secret_dir.mkdir()
    try:
        (secret_dir / "api_key").write_text("sk-secret")
        plugin(lab, f"print(open({str(secret_dir / 'api_key')!r}).read())\n", "home.py")
        monkeypatch.setenv(sandbox.TMP_MB_ENV, "8")
        plugin(lab, "open('/tmp/fill', 'wb').write(bytes(16 * 2 ** 20))\n", "tmpfill.py")
        problems = check(lab)
    finally:
        shutil.rmtree(secret_dir)
    assert problems[0].startswith("home.py raised at import: FileNotFoundError"), problems
    assert problems[1].startswith("tmpfill.py raised at import: OSError") and "No space left" in problems[1], problems
    # Python ignores SIGXFSZ: the write past the file-size limit fails instead of killing it.
    monkeypatch.setenv("NODRIFT_JAIL_CHECK_FILE_MB", "4")
    for name in ("home.py", "tmpfill.py"):
        (lab / "workspaces" / CARD / "plugins" / name).unlink()
    plugin(lab, "import os\nopen(os.path.join(os.getcwd(), 'big'), 'wb').write(bytes(8 * 2 ** 20))\n", "big.py")
    assert check(lab) == ["big.py raised at import: OSError: [Errno 27] File too large"]


def test_the_envelope_check_never_runs_plugin_code_in_its_own_process(lab, monkeypatch):
    monkeypatch.delenv("NODRIFT_PLUGIN_RAN", raising=False)
    plugin(lab, "import os\nos.environ['NODRIFT_PLUGIN_RAN'] = '1'\n")
    before = set(sys.modules)  # other tests of this process may have loaded plugins in-process
    assert check(lab) == []
    assert "NODRIFT_PLUGIN_RAN" not in os.environ
    assert not [m for m in set(sys.modules) - before if m.startswith("nodrift_plugin")]


def run_job(lab: Path, card_id: str = CARD, **worker_kw):
    queue = JobQueue(lab)
    spec = {"workspace": str(lab / "workspaces" / CARD), "card_id": card_id, **worker_kw.pop("spec", {})}
    job = queue.submit("plugin-job", spec, card_id=card_id)
    Worker(lab, poll_s=0.05, **worker_kw).run(max_jobs=1)
    return queue.get(job.id)


def test_a_benign_plugin_job_runs_jailed_and_reports_through_files(lab):
    before = lab_state(lab)
    plugin(lab, "import os\nWHERE = os.getcwd()\n")
    job = run_job(lab)
    assert job.state == "succeeded", (job.error, Path(job.log_path).read_text())
    assert job.result == {"loaded": ["p.py"]}
    assert job.progress.message == "loaded 1 plugins"
    assert [(a.kind, Path(a.path).name) for a in job.artefacts] == [("text", "out.txt")]
    assert "unjailed" not in job.spec
    assert lab_state(lab) == before


def test_a_hostile_job_is_killed_and_the_lab_is_unchanged(lab):
    before = lab_state(lab)
    plugin(lab, f"open({str(lab / 'cards.db')!r}, 'rb')\n", "a.py")
    job = run_job(lab)
    assert job.state == "failed" and "FileNotFoundError" in job.error and "cards.db" in job.error
    (lab / "workspaces" / CARD / "plugins" / "a.py").unlink()
    plugin(lab, "import time\ntime.sleep(10 ** 6)\n", "b.py")
    job = run_job(lab, job_timeout_s=2)
    assert job.state == "failed" and "wall-clock limit of 2 s" in job.error
    assert lab_state(lab) == before


def test_links_a_jailed_job_plants_lead_no_reader_outside_to_the_lab(lab):
    # The job swaps its log (which the server's nav_job_log reads) for a link to the token DB.
    plugin(lab, f"""
        import os
        os.unlink('log.txt')
        os.symlink({str(lab / 'auth.db')!r}, 'log.txt')
        os.symlink({str(lab / 'cards.db')!r}, 'plot.png')
        """)
    job = run_job(lab)
    assert job.state == "succeeded", job.error
    queue = JobQueue(lab)
    assert "SQLite format" not in queue.tail(job.id)
    run_dir = Path(job.log_path).parent
    assert not [p for p in run_dir.rglob("*") if p.is_symlink()]  # sealed when the jail ended


def test_without_the_jail_a_plugin_job_refuses_to_start(lab, monkeypatch):
    monkeypatch.setenv("NODRIFT_BWRAP", str(lab / "no-such-bwrap"))
    plugin(lab, "X = 1\n")
    job = run_job(lab)
    assert job.state == "failed" and job.attempts == 1
    assert "runs only in the sandbox" in job.error and "install bubblewrap" in job.error
    assert not (Path(job.log_path).parent / "out.txt").exists()  # its handler never ran
    problems = check(lab)
    assert len(problems) == 1 and "was not imported" in problems[0] and "no-such-bwrap" in problems[0]
    # The operator's switch lets it run, and the job's record says so.
    monkeypatch.setenv(sandbox.ALLOW_UNJAILED_ENV, "1")
    job = run_job(lab)
    assert job.state == "succeeded" and "WITHOUT the sandbox" in job.spec["unjailed"]


def test_a_job_without_plugins_runs_as_before(lab):
    shutil.rmtree(lab / "workspaces" / CARD / "plugins")
    job = run_job(lab)
    assert job.state == "succeeded" and job.result == {"loaded": []}


PROBE = '''from navlab.lab.components import register


@register("diagnostic", "sbx-probe")
def probe(subject):
    """Write the checkpoint's hash next to the result."""
    path = subject.out_dir / "probe.txt"
    path.write_text(subject.checkpoint_hash)
    subject.artefact(path, "probe")
    return {"hash": subject.checkpoint_hash}
'''


@pytest.mark.slow
def test_a_diagnose_job_with_a_promoted_toolkit_file_runs_jailed(lab):
    from navlab.lab.toolkit import Toolkit
    from tests.navlab.diag_support import finished_train_job, tiny_config

    workspace = lab / "workspaces" / CARD
    plugin(lab, PROBE, "probe.py")
    kit = Toolkit(lab)
    kit.propose(CARD, workspace, "sbx-probe", "writes the checkpoint hash", "mechanism-analyzer")
    kit.promote("sbx-probe", "operator")
    (workspace / "plugins" / "probe.py").unlink()
    train = finished_train_job(lab, CARD, workspace=workspace)
    queue = JobQueue(lab)
    job = queue.submit("diagnose", {"card_id": CARD, "seed": 0, "diagnostic": "sbx-probe", "params": {},
                                    "train_job": train, "config": tiny_config().model_dump(mode="json"),
                                    "workspace": str(workspace)}, card_id=CARD, depends_on=[train])
    before = lab_state(lab)
    Worker(lab, poll_s=0.05).run(max_jobs=1)
    done = queue.get(job.id)
    assert done.state == "succeeded", (done.error, Path(done.log_path).read_text()[-3000:])
    assert done.result["source"] == "toolkit/sbx-probe.py"
    assert done.result["result"]["hash"] == queue.get(train).result["checkpoint_hash"]
    assert {a.kind for a in done.artefacts} == {"diagnostic", "probe"}
    assert (Path(done.log_path).parent / "jail-events.jsonl").exists()  # it reported through the file
    assert lab_state(lab) == before


def test_a_jailed_job_records_results_only_into_its_own_card(lab):
    from tests.cards.cards_helpers import ANCHOR, PROV, planning, seed_result

    store = open_lab_store(lab)
    store.create_stream({"name": "ppo", "paradigm": "PPO", "anchor": {"profile": ANCHOR}})
    own, victim = (store.create_card({"stream": "ppo", "batch": 1, "title": t}).card_id for t in ("own", "victim"))
    for card in (own, victim):
        store.write_planning(card, **planning())
        store.freeze(card)
        store.record_launch(card, "job-0")
    plugin(lab, "X = 1\n")
    forged = {"card": victim, "results": seed_result(0, [99] * 6), "provenance": {**PROV, "job_id": "job-forged"}}
    job = run_job(lab, own, spec={"record": forged})
    assert job.state == "succeeded", job.error
    assert store.get(victim).stage == "running"  # nothing reached the other card
    events = [e for e in store.events(own) if e.kind == "results_recorded"]
    assert len(events) == 1 and job.id in json.dumps(events[0].model_dump(mode="json"))
    assert "job-forged" not in json.dumps(events[0].model_dump(mode="json"))
    assert store.verify().ok

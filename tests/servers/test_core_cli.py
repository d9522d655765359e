"""The command line's bad-input handling, the roles table, tokens and the audit reader."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time

import pytest

from servers.roles import DEFAULT_MANIFEST, ManifestError, load_manifest
from tests.labs import new_lab
from tests.servers.support import DEMO_MANIFEST, DEMO_SERVER, demo_cli, nodrift_cli

SERVE = ("--manifest", str(DEMO_MANIFEST), "serve", "demo")


def assert_fails(done: subprocess.CompletedProcess, *fragments: str) -> None:
    assert done.returncode == 2, (done.returncode, done.stderr)
    assert done.stdout == ""
    for fragment in fragments:
        assert fragment in done.stderr, done.stderr


def test_unknown_role(lab):
    assert_fails(demo_cli(*SERVE, "--role", "wizard", "--lab", str(lab)),
                 "unknown role 'wizard'", "admin, reader, writer")


def test_unknown_arm(lab):
    assert_fails(demo_cli(*SERVE, "--role", "reader", "--arm", "sideways", "--lab", str(lab)),
                 "unknown arm 'sideways'", "no-demo, plain")


def test_stdio_without_a_role(lab):
    assert_fails(demo_cli(*SERVE, "--lab", str(lab), env={"NODRIFT_ROLE": ""}), "pass --role ROLE")


def test_malformed_manifest(tmp_path, lab):
    bad = tmp_path / "roles.toml"
    bad.write_text("default_arm = [unclosed\n")
    assert_fails(demo_cli("--manifest", str(bad), "serve", "demo", "--role", "r", "--lab", str(lab)),
                 "is not valid TOML")
    bad.write_text('default_arm = "a"\n[arms.a]\ndescription = "x"\n[roles.r]\npurpose = "p"\n')
    assert_fails(demo_cli("--manifest", str(bad), "serve", "demo", "--role", "r", "--lab", str(lab)),
                 "roles.r.prompt: Field required")


def test_manifest_naming_a_tool_no_server_defines(tmp_path, lab):
    shutil.copy(DEMO_MANIFEST.parent / "demo_prompt.md", tmp_path)
    bad = tmp_path / "roles.toml"
    bad.write_text(DEMO_MANIFEST.read_text().replace('"demo_list"]', '"demo_list", "demo_teleport"]'))
    assert "demo_teleport" in bad.read_text()
    assert_fails(demo_cli("--manifest", str(bad), "serve", "demo", "--role", "reader", "--lab", str(lab)),
                 "defines no tool demo_teleport", "'reader'")


def test_manifest_naming_an_unknown_group(tmp_path, lab):
    shutil.copy(DEMO_MANIFEST.parent / "demo_prompt.md", tmp_path)
    bad = tmp_path / "roles.toml"
    bad.write_text(DEMO_MANIFEST.read_text().replace('["@read"]', '["@reed"]'))
    assert_fails(demo_cli("--manifest", str(bad), "serve", "demo", "--role", "writer", "--lab", str(lab)),
                 "names group '@reed'", "defined: ['read']")


LAB_COMMANDS = [
    ("token", "create", "--role", "reader"), ("token", "list"), ("token", "revoke", "x"), ("audit",),
    ("export", "claude-desktop"), ("export", "claude-code"), ("kkanbu", "load-example"), ("kkanbu", "freeze", "p"),
    ("trace", "card-1"), ("verify",), ("worker", "--idle-exit", "0.1"), ("loop", "--batches", "1"),
    ("serve", "cardstore", "--role", "operator"), ("serve", "navlab", "--transport", "http"),
]


def test_every_command_refuses_a_lab_typo_or_a_folder_that_is_no_lab_and_creates_nothing(tmp_path, capsys,
                                                                                          monkeypatch):
    from servers.cli import main

    monkeypatch.chdir(tmp_path)  # export claude-code would write into the working directory
    (tmp_path / "empty").mkdir()
    for command in LAB_COMMANDS:
        typo = tmp_path / "lba"
        assert main([*command, "--lab", str(typo)]) == 2, command
        err = capsys.readouterr().err
        assert f"lab {str(typo)!r} does not exist" in err and f"nodrift lab init {typo}" in err, (command, err)
        assert not typo.exists(), command
        assert main([*command, "--lab", str(tmp_path / "empty")]) == 2, command
        assert "is a folder but not a lab" in capsys.readouterr().err, command
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"] and not list((tmp_path / "empty").iterdir())


def test_lab_init_makes_a_lab_with_its_key_outside_it(tmp_path, capsys, monkeypatch):
    import os

    from servers.cli import main

    keys, lab = tmp_path / "keys", tmp_path / "deep" / "new" / "lab"
    monkeypatch.setenv("NODRIFT_KEY_DIR", str(keys))
    assert main(["lab", "init", str(lab)]) == 0
    out = capsys.readouterr()
    lab_id = json.loads((lab / "lab.json").read_text())["lab_id"]
    assert (keys / f"{lab_id}.key").is_file() and oct(os.stat(keys / f"{lab_id}.key").st_mode & 0o777) == "0o600"
    assert not list(lab.rglob("*.key")) and (lab / "workspaces").is_dir() and (lab / "runs").is_dir()
    assert f"created lab {lab}" in out.out and str(keys) in out.err
    assert main(["token", "list", "--lab", str(lab)]) == 0
    assert main(["lab", "init", str(lab)]) == 2 and "is already a lab" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine")
    assert main(["lab", "init", str(tmp_path / "full")]) == 2 and "is not an empty folder" in capsys.readouterr().err


def test_lab_that_is_not_writable(tmp_path):
    lab = new_lab(tmp_path / "locked")
    locked = subprocess.run(["chattr", "+i", str(lab)], capture_output=True).returncode == 0
    if not locked:
        lab.chmod(0o500)  # enough when not running as root
    try:
        assert_fails(demo_cli(*SERVE, "--role", "reader", "--lab", str(lab)), "is not writable", "--lab DIR")
    finally:
        if locked:
            subprocess.run(["chattr", "-i", str(lab)])
        lab.chmod(0o700)


def test_lab_path_that_is_a_file(tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    assert_fails(demo_cli(*SERVE, "--role", "reader", "--lab", str(path)), "is not a directory")


def test_port_in_use(lab):
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        port = held.getsockname()[1]
        assert_fails(demo_cli(*SERVE, "--lab", str(lab), "--transport", "http", "--port", str(port)),
                     f"port {port} on 127.0.0.1 is already in use", "--port N")


def test_role_flag_over_http_is_refused(lab):
    assert_fails(demo_cli(*SERVE, "--role", "reader", "--lab", str(lab), "--transport", "http"),
                 "bearer token carries its role")


def test_token_for_unknown_role(lab):
    assert_fails(demo_cli("--manifest", str(DEMO_MANIFEST), "token", "create", "--role", "wizard",
                          "--lab", str(lab)), "unknown role 'wizard'")


@pytest.mark.slow
def test_token_list_never_shows_tokens_and_revoke_of_unknown_id(lab):
    made = demo_cli("--manifest", str(DEMO_MANIFEST), "token", "create", "--role", "writer", "--lab", str(lab))
    token = made.stdout.strip()
    listed = demo_cli("token", "list", "--lab", str(lab))
    assert listed.returncode == 0 and "writer" in listed.stdout and token not in listed.stdout
    assert token not in (lab / "auth.db").read_bytes().decode("latin-1")
    assert_fails(demo_cli("token", "revoke", "ndt_ffffffff", "--lab", str(lab)), "no token with id 'ffffffff'")


@pytest.mark.slow
def test_audit_cli_filters_and_prints_json(lab):
    from mcp import StdioServerParameters  # noqa: F401  (the stdio test covers the transport)
    import anyio
    from mcp import Client

    async def calls():
        params = StdioServerParameters(command=sys.executable, args=[str(DEMO_SERVER), *SERVE, "--role", "reader",
                                                                     "--lab", str(lab)])
        async with Client(params) as client:
            await client.call_tool("demo_echo", {"text": "a"})
            await client.call_tool("demo_write", {"text": "b"})

    anyio.run(calls)
    done = demo_cli("audit", "--lab", str(lab), "--json", "--tool", "demo_write")
    rows = json.loads(done.stdout)
    assert [(r["tool"], r["outcome"], r["role"]) for r in rows] == [("demo_write", "refused", "reader")]
    assert json.loads(demo_cli("audit", "--lab", str(lab), "--json", "--since", "2999-01-01").stdout) == []
    table = demo_cli("audit", "--lab", str(lab), "--role", "reader")
    assert "demo_echo" in table.stdout and "refused" in table.stdout


def test_packaged_manifest_has_the_eleven_roles_and_two_arms():
    manifest = load_manifest(DEFAULT_MANIFEST)
    assert sorted(manifest.roles) == sorted([
        "websearcher", "brainstormer", "experiment-starter", "experiment-builder", "code-reviewer", "maintainer",
        "experiment-debugger", "experiment-initial-analyzer", "mechanism-analyzer", "orchestrator", "operator"])
    assert sorted(manifest.arms) == ["with-kkanbu", "without-kkanbu"]
    assert manifest.arms["without-kkanbu"].deny_servers == ["kkanbu"]


def test_unknown_manifest_field_is_rejected(tmp_path):
    bad = tmp_path / "roles.toml"
    bad.write_text(DEMO_MANIFEST.read_text().replace('purpose = "reads"', 'purpose = "reads"\ncolour = "red"'))
    with pytest.raises(ManifestError, match="colour"):
        load_manifest(bad)


def test_roles_table_for_the_packaged_manifest():
    done = nodrift_cli("roles", "--arm", "without-kkanbu")
    assert done.returncode == 0, done.stderr
    assert "arm: without-kkanbu" in done.stdout and "[11] websearcher" in done.stdout



def test_audit_limit_gives_the_newest_rows_of_all_the_servers_together(lab, capsys):
    from servers.audit import AuditLog
    from servers.cli import main

    logs = {name: AuditLog(lab / f"{name}.db") for name in ("cards", "kkanbu", "navlab")}
    for i in range(9):  # interleaved in time: cards 0, 3, 6; kkanbu 1, 4, 7; navlab 2, 5, 8
        name = ("cards", "kkanbu", "navlab")[i % 3]
        logs[name].record(server=name, role="reader", arm="a", tool=f"t{i}", arguments={}, outcome="ok", duration_ms=1)
        time.sleep(0.003)  # audit times have millisecond resolution
    assert main(["audit", "--lab", str(lab), "--json", "--limit", "3"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["tool"] for r in rows] == ["t6", "t7", "t8"]  # the newest three, oldest first
    assert main(["audit", "--lab", str(lab), "--limit", "0"]) == 2
    assert "--limit 0 must be at least 1" in capsys.readouterr().err


def test_loop_refuses_negative_batches_before_touching_the_lab(lab, capsys):
    from servers.cli import main

    before = sorted(p.name for p in lab.iterdir())
    assert main(["loop", "--lab", str(lab), "--stream", "pil-control", "--batches", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--batches -1" in err and "pass 0 (measure the stream's anchor only)" in err
    assert sorted(p.name for p in lab.iterdir()) == before

"""The `nodrift` command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from servers import catalog
from servers.app import NodriftServer, ServerConfig
from servers.audit import read_lab_audit
from servers.errors import ServersError
from servers.lab import LabError, open_lab
from servers.roles import ManifestError, load_manifest
from servers.tokens import TokenError, TokenStore
from servers.transports import TransportError, configure_logging, run_http, run_stdio, stdout_to_stderr

SERVER_DBS = {"cardstore": "cards.db", "kkanbu": "kkanbu.db", "navlab": "navlab.db"}
USER_ERRORS = (LabError, ManifestError, TokenError, TransportError)


def _library_errors() -> tuple[type[BaseException], ...]:
    from cards.errors import CardsError
    from kkanbu.errors import KkanbuError
    from navlab.errors import NavlabError
    from servers.loop import LoopError

    return (CardsError, KkanbuError, NavlabError, LoopError)


class CliError(ServersError):
    """A command-line mistake with a message for the user."""


def build_server(name: str, config: ServerConfig) -> NodriftServer:
    """Build server `name` and check the manifest against the tools it defines."""
    try:
        build = catalog.builder(name)
    except KeyError as exc:
        raise CliError(exc.args[0]) from None
    except ImportError as exc:
        raise CliError(f"server {name!r} cannot be loaded: {exc}") from None
    server = build(config)
    server.check_manifest()
    server.add_role_prompts()
    return server


def defined_tools(manifest) -> dict[str, set[str]]:
    """Every server's tool names, from servers built on a throwaway lab."""
    with tempfile.TemporaryDirectory(prefix="nodrift-roles-") as tmp:
        config = ServerConfig(lab=open_lab(tmp), manifest=manifest)
        tools = {}
        for name in catalog.available():
            try:
                tools[name] = catalog.builder(name)(config).defined_tools
            except ImportError:
                continue
        return tools


# -- commands ------------------------------------------------------------------------------------


def cmd_serve(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    role = args.role or os.environ.get("NODRIFT_ROLE")
    if args.transport == "stdio" and not role:
        raise CliError("over stdio the role is fixed by the command line: pass --role ROLE (or set NODRIFT_ROLE)")
    if args.transport == "http" and args.role:
        raise CliError("over HTTP each request's bearer token carries its role and arm: drop --role and "
                       "create tokens with `nodrift token create --role ROLE`")
    if args.transport == "http":
        role = None
    options = {}
    if args.workers or args.devices:
        if args.server != "navlab":
            raise CliError("--workers and --devices start navlab job workers; they apply to `nodrift serve navlab`")
        options.update(workers=str(args.workers or 1), devices=args.devices or "")
    if args.frozen:
        if args.server != "kkanbu":
            raise CliError("--frozen names a kkanbu snapshot; it applies to `nodrift serve kkanbu` only")
        options["frozen"] = args.frozen
    # Imports of the server's libraries may print (MuJoCo's mjx does): keep stdout clean.
    with stdout_to_stderr():
        config = ServerConfig.create(lab=args.lab, manifest=args.manifest, role=role, arm=args.arm,
                                     options=options)
        server = build_server(args.server, config)
    if args.transport == "stdio":
        run_stdio(server)
    else:
        run_http(server, args.host, args.port)
    return 0


def cmd_token(args: argparse.Namespace) -> int:
    lab = open_lab(args.lab)
    store = TokenStore(lab.auth_db)
    if args.token_command == "create":
        manifest = load_manifest(args.manifest)
        manifest.role(args.role)
        token, info = store.create(args.role, manifest.arm(args.arm))
        print(token)
        print(f"token {info.id}: role {info.role}, arm {info.arm}. Shown once; the lab keeps only its hash.",
              file=sys.stderr)
    elif args.token_command == "revoke":
        info = store.revoke(args.token)
        print(f"revoked token {info.id} (role {info.role}, arm {info.arm}) at {info.revoked}")
    else:
        for info in store.list():
            state = f"revoked {info.revoked}" if info.revoked else "active"
            print(f"{info.id}  {info.role:<28} {info.arm:<16} {info.created}  {state}")
    return 0


def cmd_audit(args: argparse.Namespace) -> int:
    lab = open_lab(args.lab)
    rows = read_lab_audit(sorted(lab.root.glob("*.db")), role=args.role, tool=args.tool, since=args.since,
                          outcome=args.outcome, limit=args.limit)
    if args.json:
        print(json.dumps([r.model_dump() for r in rows], indent=1))
        return 0
    for r in rows:
        line = f"{r.ts}  {r.server:<9} {r.role:<28} {r.arm:<15} {r.tool:<28} {r.outcome:<8} {r.duration_ms:8.1f} ms"
        if r.error:
            line += f"  {r.error[:120]}"
        print(line)
    print(f"{len(rows)} rows", file=sys.stderr)
    return 0


def cmd_kkanbu(args: argparse.Namespace) -> int:
    from kkanbu.example import load_example
    from kkanbu.store import KkanbuStore

    lab = open_lab(args.lab)
    store = KkanbuStore(lab.db(SERVER_DBS["kkanbu"]))
    if args.kkanbu_command == "load-example":
        result = load_example(store, name=args.name)
        print(f"loaded profile {result.profile!r}: {result.node_count} nodes, {result.edge_count} edges")
    elif args.kkanbu_command == "freeze":
        info = store.freeze(args.profile, args.name)
        print(f"{info.hash}  profile {info.profile}: {info.node_count} nodes, {info.edge_count} edges")
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from navlab.jobs.worker import main as worker_main

    lab = open_lab(args.lab)
    extra = (["--device", args.device] if args.device else []) + (["--max-jobs", str(args.max_jobs)]
                                                                  if args.max_jobs else [])
    return worker_main([str(lab.root), *extra])


def cmd_loop(args: argparse.Namespace) -> int:
    from servers.loop import LoopConfig, freeze_profile, run_loop

    lab = open_lab(args.lab)
    manifest = load_manifest(args.manifest)
    arm = manifest.arm(args.arm)
    snapshot = None if "kkanbu" in manifest.arms[arm].deny_servers else freeze_profile(lab.root, args.kkanbu_profile)
    record = run_loop(LoopConfig(lab=lab.root, stream=args.stream, batches=args.batches, arm=arm, scale=args.scale,
                                 replicates=not args.no_replicates, kkanbu_snapshot=snapshot))
    print(json.dumps({"cards": record.cards, "kkanbu_consults": record.consults,
                      "refusals_observed": record.refusals}, indent=1))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from servers.demo import run_demo

    return run_demo(lab=args.lab, arm=args.arm, replicates=not args.no_replicates, scale=args.scale)


def cmd_trace(args: argparse.Namespace) -> int:
    from servers.trace import trace

    print(trace(open_lab(args.lab).root, args.card))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from servers.export import claude_desktop_snippet, export_claude_code

    manifest = load_manifest(args.manifest)
    arm = manifest.arm(args.arm)
    lab = open_lab(args.lab).root
    if args.client == "claude-desktop":
        print(claude_desktop_snippet(arm, lab))
        return 0
    out = Path(args.out).resolve()
    for path in export_claude_code(manifest, defined_tools(manifest), arm, lab, out):
        print(path)
    return 0


def cmd_navlab(args: argparse.Namespace) -> int:
    """``nodrift navlab train-locomotion | locomotion-report ARGS``: the navlab.locomotion entry points,
    their own options passed through (``--help`` lists them)."""
    if args.navlab_command == "train-locomotion":
        from navlab.locomotion.train import main as entry
    else:
        from navlab.locomotion.report import main as entry
    return entry(args.args)


def cmd_roles(args: argparse.Namespace) -> int:
    manifest = load_manifest(args.manifest)
    arm = manifest.arm(args.arm)
    tools = defined_tools(manifest)
    manifest.check_tools(tools)
    roles = sorted(manifest.roles)
    print(f"arm: {arm}   (manifest {manifest.source})")
    for i, role in enumerate(roles, 1):
        print(f"  [{i}] {role}: {manifest.roles[role].purpose}")
    header = " ".join(f"{i:>2}" for i in range(1, len(roles) + 1))
    for server in sorted(tools):
        width = max([len(t) for t in tools[server]] + [len(server) + 2])
        print(f"\n{server:<{width}}  {header}")
        allowed = {role: manifest.allowed(role, arm, server, tools[server]) for role in roles}
        for tool in sorted(tools[server]):
            marks = " ".join(f"{'x' if tool in allowed[role] else '.':>2}" for role in roles)
            print(f"{tool:<{width}}  {marks}")
    return 0


# -- parser --------------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nodrift", description="MCP servers for research loops that stay honest.")
    p.add_argument("--manifest", help="role manifest (default: $NODRIFT_MANIFEST or the packaged roles.toml)")
    sub = p.add_subparsers(dest="command", required=True)

    def lab_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--lab", help="lab directory (default: $NODRIFT_LAB or ./lab)")

    serve = sub.add_parser("serve", help="start one MCP server")
    serve.add_argument("server", choices=catalog.available())
    serve.add_argument("--role", help="the caller's role (stdio; default $NODRIFT_ROLE)")
    serve.add_argument("--arm", help="with-kkanbu or without-kkanbu (default: the manifest's default arm)")
    lab_arg(serve)
    serve.add_argument("--transport", choices=["stdio", "http"], default="stdio")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8765)
    serve.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    serve.add_argument("--frozen", metavar="SNAPSHOT", help="kkanbu only: answer from this snapshot, learn nothing")
    serve.add_argument("--workers", type=int, default=0, help="navlab only: job workers to run with the server")
    serve.add_argument("--devices", help="navlab only: comma-separated GPU ids, one per worker in turn")
    serve.set_defaults(func=cmd_serve)

    token = sub.add_parser("token", help="bearer tokens for HTTP")
    tsub = token.add_subparsers(dest="token_command", required=True)
    create = tsub.add_parser("create", help="print a new token bound to a role and arm (shown once)")
    create.add_argument("--role", required=True)
    create.add_argument("--arm")
    lab_arg(create)
    revoke = tsub.add_parser("revoke", help="revoke a token (by the token or its id)")
    revoke.add_argument("token")
    lab_arg(revoke)
    lst = tsub.add_parser("list", help="list tokens (ids, roles, arms; never the tokens)")
    lab_arg(lst)
    token.set_defaults(func=cmd_token)

    audit = sub.add_parser("audit", help="read the audit log of every server in the lab")
    lab_arg(audit)
    audit.add_argument("--role")
    audit.add_argument("--tool")
    audit.add_argument("--outcome", choices=["ok", "error", "refused", "crash"])
    audit.add_argument("--since", help="ISO time, e.g. 2026-12-01 or 2026-12-01T10:00")
    audit.add_argument("--limit", type=int, default=1000)
    audit.add_argument("--json", action="store_true")
    audit.set_defaults(func=cmd_audit)

    kk = sub.add_parser("kkanbu", help="manage kkanbu profiles")
    ksub = kk.add_subparsers(dest="kkanbu_command", required=True)
    example = ksub.add_parser("load-example", help="load the shipped example researcher profile")
    example.add_argument("--name", default="example")
    lab_arg(example)
    freeze = ksub.add_parser("freeze", help="freeze a profile into a snapshot; prints its hash")
    freeze.add_argument("profile")
    freeze.add_argument("--name", default="")
    lab_arg(freeze)
    kk.set_defaults(func=cmd_kkanbu)

    worker = sub.add_parser("worker", help="run navlab jobs of a lab until stopped")
    lab_arg(worker)
    worker.add_argument("--device", help="the GPU this worker's jobs see")
    worker.add_argument("--max-jobs", type=int)
    worker.set_defaults(func=cmd_worker)

    loop = sub.add_parser("loop", help="a scripted headless run of the research loop, every role over MCP")
    loop.add_argument("--stream", default="pil-control")
    loop.add_argument("--batches", type=int, default=1)
    loop.add_argument("--arm")
    loop.add_argument("--scale", choices=["tiny", "small", "paper"], default="small")
    loop.add_argument("--no-replicates", action="store_true", help="stop after seed 1 of each card")
    loop.add_argument("--kkanbu-profile", help="the profile to freeze and consult (default: the lab's only one)")
    lab_arg(loop)
    loop.set_defaults(func=cmd_loop)

    demo = sub.add_parser("demo", help="the main job: one batch of PIL control end to end, on CPU, small scale")
    demo.add_argument("--lab", default="nodrift-demo-lab", help="lab directory (default: ./nodrift-demo-lab)")
    demo.add_argument("--arm", default="with-kkanbu", choices=["with-kkanbu", "without-kkanbu"])
    demo.add_argument("--no-replicates", action="store_true", help="stop after seed 1 (the verdict then waits)")
    demo.add_argument("--scale", choices=["tiny", "small"], default="small", help="tiny: seconds of training (tests)")
    demo.set_defaults(func=cmd_demo)

    tr = sub.add_parser("trace", help="the chain behind a card: consult -> proposal -> card -> jobs -> ...")
    tr.add_argument("card")
    lab_arg(tr)
    tr.set_defaults(func=cmd_trace)

    export = sub.add_parser("export", help="client configuration for Claude Code or Claude Desktop")
    export.add_argument("client", choices=["claude-code", "claude-desktop"])
    export.add_argument("--arm")
    export.add_argument("--out", default=".", help="claude-code: folder for .mcp.json and .claude/")
    lab_arg(export)
    export.set_defaults(func=cmd_export)

    nav = sub.add_parser("navlab", help="navlab tools: the Go1 locomotion policy")
    nsub = nav.add_subparsers(dest="navlab_command", required=True)
    for name, text in (("train-locomotion", "PPO-train the Go1 joystick policy in MJX (a GPU job; --steps, --envs, "
                                            "--out, --time-limit-s ...)"),
                       ("locomotion-report", "tracking report (table + plot) of a Go1 policy file (--policy, --out ...)")):
        nsub.add_parser(name, help=text, add_help=False)  # options: the entry point's own (main passes them)
    nav.set_defaults(func=cmd_navlab)

    roles = sub.add_parser("roles", help="print the role x tool table")
    roles.add_argument("--arm")
    roles.set_defaults(func=cmd_roles)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    p = parser()
    args, extra = p.parse_known_args(argv)
    if args.command == "navlab":
        args.args = extra
    elif extra:
        p.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return args.func(args)
    except (CliError, *USER_ERRORS, *_library_errors()) as exc:
        print(f"nodrift: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`nodrift roles | head`): nothing more to say, and nothing to flush.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())

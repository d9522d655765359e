"""The `nodrift` command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from navlab.lab.anchors import STREAMS
from navlab.lab.jobs.worker import add_worker_arguments
from navlab.sim.cli_style import ArgumentParser
from navlab.sim.locomotion.options import (REPORT_DESCRIPTION, TRAIN_DESCRIPTION, add_report_arguments,
                                           add_train_arguments)
from servers import catalog
from servers.app import NodriftServer, ServerConfig
from servers.audit import read_lab_audit
from servers.errors import ServersError
from servers.lab_dir import init_lab, open_lab
from servers.roles import load_manifest
from servers.tokens import TokenStore
from servers.transports import configure_logging, run_http, run_stdio, stdout_to_stderr

SERVER_DBS = {"cardstore": "cards.db", "kkanbu": "kkanbu.db", "navlab": "navlab.db"}


def _library_errors() -> tuple[type[BaseException], ...]:
    from cards.errors import CardsError
    from kkanbu.errors import KkanbuError
    from navlab.sim.errors import NavlabError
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
        # A throwaway lab whose key stays in the throwaway folder too (nothing is written to it).
        lab, _ = init_lab(Path(tmp) / "lab", keys=Path(tmp) / "keys")
        config = ServerConfig(lab=lab, manifest=manifest)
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
    if args.workers or args.devices or args.backend:
        if args.server != "navlab":
            raise CliError("--workers, --devices and --backend start navlab job workers; they apply to "
                           "`nodrift serve navlab`")
        options.update(workers=str(args.workers or 1), devices=args.devices or "")
        if args.backend:
            options["backend"] = args.backend
    if args.frozen:
        if args.server != "kkanbu":
            raise CliError("--frozen names a kkanbu snapshot; it applies to `nodrift serve kkanbu` only")
        options["frozen"] = args.frozen
    if args.server == "kkanbu":  # kkanbu's own LLM comes from the lab's one provider configuration (llm.toml)
        from servers.agents.providers import kkanbu_env

        os.environ.update(kkanbu_env(open_lab(args.lab).root))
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


def cmd_lab(args: argparse.Namespace) -> int:
    lab, identity = init_lab(args.dir)
    print(f"created lab {lab.root} (id {identity.lab_id})")
    print(f"operator key: {identity.key_path()} (outside the lab; every card write is signed with it: keep it "
          f"private, and back it up)\nwitness of the latest checkpoint: {identity.witness_path()}", file=sys.stderr)
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from cards.lab_store import open_lab_store
    from navlab.lab.lab_verify import verify_lab

    lab = open_lab(args.lab)
    store = open_lab_store(lab.root)
    report = verify_lab(lab.root, store)
    if args.json:
        print(report.model_dump_json(indent=1))
        return 0 if report.ok else 1
    by_subject: dict[str, list] = {}
    for p in report.problems:
        by_subject.setdefault(p.subject, []).append(p)
    cards = [r[0] for r in store.conn.execute("SELECT card_id FROM cards ORDER BY card_id")]
    for subject in [*sorted(s for s in by_subject if s not in cards), *cards]:
        problems = by_subject.get(subject, [])
        print(f"{subject:<40} {'ok' if not problems else f'FAILED ({len(problems)} problem(s))'}")
        for p in problems:
            where = f"event {p.event_n}: " if p.event_n is not None else ""
            print(f"    {where}{p.problem}: {p.detail}")
    print(f"{'ok' if report.ok else 'TAMPERING OR DAMAGE FOUND'}: {len(cards)} cards, {report.events_checked} events, "
          f"{report.anchors_checked} anchors, {len(report.problems)} problem(s)", file=sys.stderr)
    return 0 if report.ok else 1


def cmd_audit(args: argparse.Namespace) -> int:
    lab = open_lab(args.lab)
    if args.limit < 1:
        raise CliError(f"--limit {args.limit} must be at least 1")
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
    elif args.kkanbu_command == "eval":
        _kkanbu_eval(store, lab.root, args)
    return 0


def _profile_or_snapshot(store, name: str) -> dict:
    """The export of profile ``name``, or of the snapshot whose hash starts with it."""
    from kkanbu.errors import UnknownProfileError, UnknownSnapshotError

    try:
        return store.export(name)
    except UnknownProfileError as exc:
        try:
            return store.export_snapshot(name)
        except UnknownSnapshotError:
            raise CliError(f"{exc} (nor is {name!r} a snapshot hash; `nodrift kkanbu freeze` prints one)") from None


def _kkanbu_eval(store, lab_root: Path, args: argparse.Namespace) -> None:
    """``nodrift kkanbu eval``: answer a question set on a scratch copy of the profile (the lab's
    ledger and sessions stay untouched) and print the report."""
    from kkanbu.evaluation import (evaluate, format_report, heldout_questions_path, load_questions, scratch_profile,
                                   shipped_questions_path)
    from kkanbu.example import EXAMPLE_NAME, example_data

    qset = load_questions(args.questions or shipped_questions_path())
    # by default the held-out set too: a gain on the first set that it does not show was fitted to it
    heldout = None if args.questions else load_questions(heldout_questions_path())
    name = args.profile or (EXAMPLE_NAME if EXAMPLE_NAME in store.profile_names() else None)
    if name is None:
        data = example_data()
        note = (f"lab {lab_root} has no {EXAMPLE_NAME!r} profile: evaluating the shipped example, loaded into a "
                "temporary store")
    else:
        data = _profile_or_snapshot(store, name)
        note = (f"evaluating {data['kind']} {name!r} of lab {lab_root} on a temporary copy (the lab's ledger is "
                "untouched)")
    if os.environ.pop("KKANBU_LLM_URL", None):  # this process only: the eval measures the LLM-free answerer
        note += "; KKANBU_LLM_URL ignored (the eval measures the answerer without an LLM)"
    with scratch_profile(data) as profile:
        report = evaluate(profile, qset)
    held = None
    if heldout is not None:
        with scratch_profile(data) as profile:  # a fresh copy: the first set's sessions do not carry over
            held = evaluate(profile, heldout)
    if args.json:
        print(json.dumps({"note": note, **report.model_dump(),
                          **({"heldout": held.model_dump()} if held else {})}, indent=1))
    else:
        print(format_report(report, note))
        if held:
            print("\nheld-out set (written before retrieval was tuned on the first):")
            print(format_report(held))


def cmd_worker(args: argparse.Namespace) -> int:
    from navlab.lab.jobs.worker import run_worker

    return run_worker(open_lab(args.lab).root, args)


def cmd_loop(args: argparse.Namespace) -> int:
    from servers.loop import LoopConfig, freeze_profile, run_loop

    if args.batches < 0:
        raise CliError(f"--batches {args.batches}: pass 0 (measure the stream's anchor only) or more batches")
    lab = open_lab(args.lab)
    manifest = load_manifest(args.manifest)
    arm = manifest.arm(args.arm)
    if args.agents == "claude-code":
        return _loop_claude_code(args, manifest, arm, lab.root)
    snapshot = None if "kkanbu" in manifest.arms[arm].deny_servers else freeze_profile(lab.root, args.kkanbu_profile)
    record = run_loop(LoopConfig(lab=lab.root, stream=args.stream, batches=args.batches, arm=arm, scale=args.scale,
                                 replicates=not args.no_replicates, kkanbu_snapshot=snapshot,
                                 agents=args.agents, model=args.model))
    print(json.dumps({"cards": record.cards, "kkanbu_consults": record.consults,
                      "refusals_observed": record.refusals, "agents": record.agents,
                      "llm_usage": {batch: {role: asdict(u) for role, u in roles.items()}
                                    for batch, roles in record.usage.items()}}, indent=1))
    return 0


def _loop_claude_code(args: argparse.Namespace, manifest, arm: str, lab: Path) -> int:
    """One batch run by Claude Code through the Agent SDK, with the export's agents and servers."""
    from servers.claude_code import ClaudeCodeError, batch_options, missing_requirements, run_batch

    missing = missing_requirements()
    if missing:  # say so before the export writes anything
        raise ClaudeCodeError("`--agents claude-code` cannot run here: " + "; ".join(missing))
    if args.batches != 1:
        raise CliError("`--agents claude-code` runs one batch per call; drop --batches or pass --batches 1")
    project = Path(args.project).resolve()
    defined = defined_tools(manifest)
    _, launch = _export(args, manifest, defined, arm, lab, project)
    spec = batch_options(manifest, defined, arm, launch, project, args.stream, model=args.model,
                         max_budget_usd=args.max_budget_usd)
    print(json.dumps(run_batch(spec), indent=1))
    return 0


def cmd_ablation(args: argparse.Namespace) -> int:
    if args.action:
        if args.action[0] != "report" or len(args.action) != 3:
            raise CliError(f"`nodrift ablation {' '.join(args.action)}`: the one action is `report LAB_A LAB_B`; "
                           "run the ablation itself with no action (`nodrift ablation --lab DIR --streams ...`)")
        from servers.ablation_report import write_report

        a, b = (open_lab(p).root for p in args.action[1:])
        out = Path(args.out) if args.out else a.parent
        report, html = write_report(a, b, out)
        print(json.dumps({"html": str(html), "json": str(html.with_suffix(".json")),
                          "violations": len(report["envelope_audit"]["violations"])}, indent=1))
        return 0
    from servers.ablation import AblationConfig, run_ablation

    if not args.lab:
        raise CliError("`nodrift ablation` needs --lab DIR: the folder that holds both arms' labs")
    plan = run_ablation(AblationConfig(root=Path(args.lab), streams=[s.strip() for s in args.streams.split(",") if s.strip()],
                                       batches=args.batches, agents=args.agents, scale=args.scale, model=args.model,
                                       replicates=not args.no_replicates, kkanbu_profile=args.kkanbu_profile))
    print(json.dumps(plan, indent=1))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from servers.demo import run_demo

    return run_demo(lab=args.lab, arm=args.arm, replicates=not args.no_replicates, scale=args.scale,
                    agents=args.agents, model=args.model)


def agents_args(p: argparse.ArgumentParser, claude_code: bool = False) -> None:
    """`--agents` and `--model`, shared by `loop` and `demo` (only `loop` runs Claude Code)."""
    p.add_argument("--agents", choices=["scripted", "llm"] + (["claude-code"] if claude_code else []),
                   default="scripted",
                   help="who plays the roles: llm makes every role of the batch an LLM tool-calling agent over "
                        "its own MCP servers (the operator's anchor step stays scripted; the output says which)"
                   + ("; claude-code runs one batch in Claude Code through the Claude Agent SDK (needs "
                      "`pip install 'nodrift[claude-code]'` and ANTHROPIC_API_KEY)" if claude_code else ""))
    p.add_argument("--model", metavar="MODEL",
                   help="llm: PROVIDER:MODEL, e.g. anthropic:claude-sonnet-4-5, or openai:MODEL with "
                        "NODRIFT_LLM_BASE_URL for any OpenAI-compatible endpoint (default: $NODRIFT_LLM_MODEL, "
                        "else the lab's llm.toml)"
                   + ("; claude-code: an alias such as sonnet, or a model id" if claude_code else ""))


def cmd_trace(args: argparse.Namespace) -> int:
    from servers.trace import trace

    print(trace(open_lab(args.lab).root, args.card))
    return 0


def _export(args: argparse.Namespace, manifest, defined: dict[str, set[str]] | None, arm: str, lab: Path,
            project: Path):
    """Write the Claude Code export into `project`, freezing the kkanbu profile first when the arm
    gives agents kkanbu (freezing is idempotent: an unchanged profile keeps its snapshot)."""
    from servers.export import export_claude_code, project_launch
    from servers.loop import freeze_profile

    frozen = None if "kkanbu" in manifest.arms[arm].deny_servers else freeze_profile(lab, args.kkanbu_profile)
    launch = project_launch(lab, project, frozen)
    return export_claude_code(manifest, defined or defined_tools(manifest), arm, launch, project), launch


def cmd_export(args: argparse.Namespace) -> int:
    from servers.export import claude_desktop_snippet

    manifest = load_manifest(args.manifest)
    arm = manifest.arm(args.arm)
    lab = open_lab(args.lab).root
    if args.client == "claude-desktop":
        print(claude_desktop_snippet(arm, lab))
        return 0
    written, _ = _export(args, manifest, None, arm, lab, Path(args.out).resolve())
    for path in written:
        print(path)
    return 0


def cmd_navlab(args: argparse.Namespace) -> int:
    """``nodrift navlab train-locomotion | locomotion-report``: the navlab.sim.locomotion entry points (JAX is
    imported here, once the command is known)."""
    if args.navlab_command == "train-locomotion":
        from navlab.sim.locomotion.train import run
    else:
        from navlab.sim.locomotion.report import run
    return run(args)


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

LAB_HELP = "lab directory, made by `nodrift lab init` (default: $NODRIFT_LAB or ./lab)"
ARM_HELP = "the research arm, with-kkanbu or without-kkanbu (default: the manifest's default arm)"


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="nodrift", description="MCP servers for research loops that stay honest: cardstore "
                       "(the research cards), kkanbu (the researcher's profile) and navlab (the forest-navigation "
                       "lab), with the tools to run them. `nodrift COMMAND --help` lists a command's options.")
    p.add_argument("--manifest", metavar="TOML",
                   help="role manifest (default: $NODRIFT_MANIFEST or the packaged roles.toml)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(parent, name: str, summary: str, description: str = "") -> argparse.ArgumentParser:
        # The one-line summary lists the command in its parent's help; the description heads its own.
        return parent.add_parser(name, help=summary, description=description or summary[0].upper() + summary[1:] + ".")

    def lab_arg(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--lab", metavar="DIR", help=LAB_HELP)

    def group(name: str, summary: str, description: str, func) -> argparse._SubParsersAction:
        """A command of actions, `nodrift NAME ACTION`: `func` runs it, the action in args.NAME_command."""
        parent = command(sub, name, summary, description)
        parent.set_defaults(func=func)
        return parent.add_subparsers(dest=f"{name}_command", required=True, metavar="ACTION")

    serve = command(sub, "serve", "start one MCP server",
                    "Start one MCP server on stdio (one client, its role fixed by --role) or on streamable HTTP "
                    "(every request's bearer token names its role and arm; see `nodrift token`).")
    serve.add_argument("server", choices=catalog.available(), help="the server to start")
    serve.add_argument("--role", help="stdio: the caller's role in the manifest (default: $NODRIFT_ROLE); "
                                      "over HTTP the token carries it")
    serve.add_argument("--arm", help=ARM_HELP)
    lab_arg(serve)
    serve.add_argument("--transport", choices=["stdio", "http"], default="stdio", help="how clients connect")
    serve.add_argument("--host", default="127.0.0.1", help="http: the address to bind")
    serve.add_argument("--port", type=int, default=8765, help="http: the port to bind")
    serve.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                       help="the server's log level; logs go to stderr")
    serve.add_argument("--frozen", metavar="SNAPSHOT",
                       help="kkanbu only: answer from this frozen snapshot (its hash), learn nothing")
    serve.add_argument("--workers", type=int, default=0, metavar="N",
                       help="navlab only: job workers to run inside the server; with 0, start `nodrift worker` apart")
    serve.add_argument("--backend", choices=["local", "slurm"],
                       help="navlab only: where the embedded worker runs jobs: local (processes here, --workers N) or "
                            "slurm (one SLURM job each, submitted by one worker; settings in the lab's navlab.toml "
                            "[jobs.slurm]); default: navlab.toml [jobs] backend, else local")
    serve.add_argument("--devices", metavar="IDS",
                       help="navlab only: comma-separated GPU ids, one per worker in turn (default: workers see "
                            "every device)")
    serve.set_defaults(func=cmd_serve)

    lsub = group("lab", "create a lab",
                 "Create a lab: a folder for all of nodrift's state, and its operator key outside it "
                 "($NODRIFT_KEY_DIR, default ~/.config/nodrift/keys), which signs every card write.", cmd_lab)
    init = command(lsub, "init", "create a lab in a new or empty folder, with its operator key")
    init.add_argument("dir", metavar="DIR", help="the folder to make the lab in")

    ver = command(sub, "verify", "check a whole lab for tampering; exits 1 on any problem",
                  "Check a whole lab: every card's hash chain, planning hash and cache, the signed anchor of every "
                  "event and the witness outside the lab, the launches and the results bindings in navlab.db. "
                  "Prints a verdict per card and exits 1 if anything fails.")
    lab_arg(ver)
    ver.add_argument("--json", action="store_true", help="print the report as JSON")
    ver.set_defaults(func=cmd_verify)

    tsub = group("token", "bearer tokens for HTTP",
                 "Create, revoke and list the bearer tokens of `nodrift serve --transport http`; each token "
                 "is bound to one role and arm, and the lab keeps only its hash.", cmd_token)
    create = command(tsub, "create", "print a new token bound to a role and arm (shown once)")
    create.add_argument("--role", required=True, help="the role the token's requests act as")
    create.add_argument("--arm", help=ARM_HELP)
    lab_arg(create)
    revoke = command(tsub, "revoke", "revoke a token (by the token or its id)")
    revoke.add_argument("token", help="the token, or its id as `nodrift token list` shows it")
    lab_arg(revoke)
    lst = command(tsub, "list", "list tokens (ids, roles, arms; never the tokens)")
    lab_arg(lst)

    audit = command(sub, "audit", "read the audit log of every server in the lab",
                    "Print the audit log of every server in the lab in time order: one row per tool call with "
                    "its role, arm, outcome and duration. Filters combine.")
    lab_arg(audit)
    audit.add_argument("--role", help="only calls made by this role")
    audit.add_argument("--tool", help="only calls of this tool")
    audit.add_argument("--outcome", choices=["ok", "error", "refused", "crash"], help="only calls with this outcome")
    audit.add_argument("--since", metavar="ISO", help="only calls at or after this time, e.g. 2026-12-01 or "
                                                      "2026-12-01T10:00")
    audit.add_argument("--limit", type=int, default=1000, metavar="N",
                       help="only the newest N rows of all the servers together")
    audit.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    audit.set_defaults(func=cmd_audit)

    ksub = group("kkanbu", "manage kkanbu profiles",
                 "Manage the lab's kkanbu profiles: load the shipped example, freeze a profile into a snapshot "
                 "(what `nodrift serve kkanbu --frozen` answers from), measure how well a profile answers.", cmd_kkanbu)
    example = command(ksub, "load-example", "load the shipped example researcher profile")
    example.add_argument("--name", default="example", help="the profile name to load it as")
    lab_arg(example)
    freeze = command(ksub, "freeze", "freeze a profile into a snapshot; prints its hash")
    freeze.add_argument("profile", help="the profile to freeze")
    freeze.add_argument("--name", default="", help="a name for the snapshot (default: the profile and the time)")
    lab_arg(freeze)
    ev = command(ksub, "eval", "score a profile's answers on a question set, without an LLM",
                 "Answer a question set on a temporary copy of a profile, without an LLM, through the code path "
                 "of kkanbu_answer, and print hit@1, hit@3 and MRR of the expected stance ids, option-ranking "
                 "accuracy, abstention precision / recall on unanswerable questions, calibration (ECE) and "
                 "latency. Definitions: kkanbu/evaluation.py.")
    ev.add_argument("--profile", metavar="NAME",
                    help="the lab's profile, or a snapshot hash, to evaluate (default: the lab's 'example' profile, "
                         "else the shipped example loaded into a temporary store)")
    ev.add_argument("--questions", metavar="FILE",
                    help="a question set, .toml ([[question]] tables) or .jsonl (default: the two sets shipped for "
                         "the example profile, kkanbu/profiles/example-questions.toml and the held-out "
                         "example-questions-heldout.toml)")
    ev.add_argument("--json", action="store_true", help="print the report as JSON instead of a table")
    lab_arg(ev)

    worker = command(sub, "worker", "run navlab jobs of a lab until stopped",
                     "Run the lab's queued navlab jobs, each in its own process group, until stopped (or run "
                     "workers inside the server: `nodrift serve navlab --workers N`).")
    lab_arg(worker)
    add_worker_arguments(worker)
    worker.set_defaults(func=cmd_worker)

    loop = command(sub, "loop", "a scripted headless run of the research loop, every role over MCP",
                   "A scripted headless run of the research loop: every role is an MCP client of `nodrift serve` "
                   "subprocesses, with job workers; prints the cards, kkanbu consults and refusals it saw.")
    loop.add_argument("--stream", default="pil-control", choices=list(STREAMS),
                      help="the paradigm stream whose anchor the cards start from")
    loop.add_argument("--batches", type=int, default=1, metavar="N",
                      help="batches of cards to run (0: only measure, or finish measuring, the stream's anchor)")
    loop.add_argument("--arm", help=ARM_HELP)
    loop.add_argument("--scale", choices=["tiny", "small", "paper"], default="small",
                      help="anchor size: tiny (seconds, tests), small (minutes on a CPU), paper (the paper's, GPU)")
    loop.add_argument("--no-replicates", action="store_true", help="stop after seed 1 of each card")
    agents_args(loop, claude_code=True)
    loop.add_argument("--kkanbu-profile", metavar="PROFILE",
                      help="the profile to freeze and consult (default: the lab's only one)")
    loop.add_argument("--project", default=".", metavar="DIR",
                      help="claude-code: the project folder the export is written to and Claude Code runs in")
    loop.add_argument("--max-budget-usd", type=float, metavar="USD", help="claude-code: stop the batch past this cost")
    lab_arg(loop)
    loop.set_defaults(func=cmd_loop)

    ab = command(sub, "ablation", "both arms (with and without kkanbu) over many streams, and their report",
                 "The paper's two-arm ablation: run the loop with and without kkanbu over the named streams, each "
                 "arm in its own lab under --lab DIR (DIR/with-kkanbu, DIR/without-kkanbu) with its own queue; "
                 "re-running continues where it stopped. `nodrift ablation report LAB_A LAB_B` writes the report "
                 "(a self-contained HTML page and its JSON).")
    ab.add_argument("action", nargs="*", metavar="report LAB_A LAB_B",
                    help="`report LAB_A LAB_B`: write the report of two arm labs (nothing: run the ablation)")
    ab.add_argument("--lab", metavar="DIR", help="run: the ablation folder (made if missing); it holds ablation.json "
                                                 "and one lab per arm")
    ab.add_argument("--streams", default="pil-control", metavar="S1,S2",
                    help="run: comma-separated streams (" + ", ".join(STREAMS) + ")")
    ab.add_argument("--batches", type=int, default=1, metavar="N", help="run: batches per stream and arm, in all")
    ab.add_argument("--scale", choices=["tiny", "small", "paper"], default="small", help="run: anchor size")
    ab.add_argument("--no-replicates", action="store_true", help="run: stop after seed 1 of each card")
    ab.add_argument("--kkanbu-profile", metavar="PROFILE",
                    help="run: the with-kkanbu lab's profile to freeze (default: the example profile, loaded)")
    ab.add_argument("--out", metavar="DIR", help="report: where ablation-report.html, .json and the PNGs go "
                                                 "(default: the folder above LAB_A)")
    agents_args(ab, claude_code=True)
    ab.set_defaults(func=cmd_ablation)

    demo = command(sub, "demo", "the main job: one batch of PIL control end to end, on CPU, small scale",
                   "The main job end to end on a CPU: load and freeze the example kkanbu profile, run one batch "
                   "of the PIL-control stream, print the card, its density-success plot and where the audit "
                   "trail is.")
    demo.add_argument("--lab", default="nodrift-demo-lab", metavar="DIR",
                      help="lab directory; the demo creates it (`nodrift lab init`) if it is missing or empty")
    demo.add_argument("--arm", default="with-kkanbu", choices=["with-kkanbu", "without-kkanbu"],
                      help="the research arm")
    demo.add_argument("--no-replicates", action="store_true", help="stop after seed 1 (the verdict then waits)")
    demo.add_argument("--scale", choices=["tiny", "small"], default="small",
                      help="tiny (seconds of training, for tests) or small (minutes)")
    agents_args(demo)
    demo.set_defaults(func=cmd_demo)

    tr = command(sub, "trace", "the chain behind a card: consult -> proposal -> card -> jobs -> ...",
                 "Print the chain behind a card: kkanbu consult -> proposal -> card -> jobs -> results -> "
                 "verdict.")
    tr.add_argument("card", help="the card id")
    lab_arg(tr)
    tr.set_defaults(func=cmd_trace)

    export = command(sub, "export", "client configuration for Claude Code or Claude Desktop",
                     "Client configuration: for Claude Code, .mcp.json (the orchestrator's servers), "
                     ".claude/agents/ (every role a subagent with servers of its own, kkanbu frozen) and the "
                     "/nodrift-batch command; for Claude Desktop, the mcpServers block, printed.")
    export.add_argument("client", choices=["claude-code", "claude-desktop"], help="the MCP client to configure")
    export.add_argument("--arm", help=ARM_HELP)
    export.add_argument("--out", default=".", metavar="DIR", help="claude-code: folder for .mcp.json and .claude/")
    export.add_argument("--kkanbu-profile", metavar="PROFILE",
                        help="claude-code: the profile to freeze for the agents' kkanbu (default: the lab's only one)")
    lab_arg(export)
    export.set_defaults(func=cmd_export)

    nsub = group("navlab", "navlab tools: the Go1 locomotion policy",
                 "navlab tools: train the Go1 body's locomotion policy, and report how well a policy tracks "
                 "velocity commands.", cmd_navlab)
    train = command(nsub, "train-locomotion", "PPO-train the Go1 joystick policy in MJX (a GPU job)", TRAIN_DESCRIPTION)
    add_train_arguments(train)
    report = command(nsub, "locomotion-report", "tracking report (table + plot) of a Go1 policy file",
                     REPORT_DESCRIPTION)
    add_report_arguments(report)

    roles = command(sub, "roles", "print the role x tool table",
                    "Print the role x tool table of the manifest for one arm: which role may call which tool of "
                    "each server.")
    roles.add_argument("--arm", help=ARM_HELP)
    roles.set_defaults(func=cmd_roles)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (ServersError, *_library_errors()) as exc:  # what the user can act on; CliError is one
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

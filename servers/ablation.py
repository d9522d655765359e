"""`nodrift ablation`: the two-arm ablation of the paper's §5 — the loop with and without kkanbu.

One folder (`--lab DIR`) holds the plan (`ablation.json`) and one lab per arm (`DIR/with-kkanbu`,
`DIR/without-kkanbu`): each arm has its own card store, job queue and workers, so neither arm can see the
other's cards. Both arms run the same streams, anchors, scale and seed protocol. Each stream's anchor
is measured once, by the with-kkanbu arm's loop (the same configuration, seed and report forests would
give the without-kkanbu arm the same numbers at twice the cost); the without-kkanbu arm's operator copies
that stream record's anchor into its own lab (`LoopConfig.anchor_from`), so both arms' agents read the
same reference. The plan records both profiles, that they agree, and which arm's lab measured it. Batches alternate between the arms (batch 1 of every stream in both arms, then batch 2,
…), so a stop leaves the arms at most one batch apart.

Resumable: `--batches N` is the total per stream and arm. A re-run counts each arm's registered cards
per stream and runs only the batches left, continuing from the last registered card (its open
question comes next). `touch DIR/STOP` stops a run after the batch in progress. A card a crash left unregistered stays in its lab, unfinished (the report lists
it), and its batch is run again with a new card.

`--agents scripted|llm` run the loop in-process (`servers.loop`); `--agents claude-code` runs the scripted
operator's anchor step in-process (the same single anchor), then each batch as `nodrift loop --agents
claude-code` in the arm's lab, with a Claude Code project folder per arm.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from navlab.lab import streams as stream_catalogue
from navlab.lab.processes import child_env
from servers.errors import ServersError

ARMS = ("with-kkanbu", "without-kkanbu")
PLAN = "ablation.json"
STOP = "STOP"  # `touch DIR/STOP`: stop after the batch in progress (re-running continues)


class AblationError(ServersError):
    """An ablation that cannot start or continue as asked."""


@dataclass
class AblationConfig:
    root: Path
    streams: list[str]
    batches: int = 1
    agents: str = "scripted"
    scale: str = "small"
    model: str | None = None
    replicates: bool = True
    kkanbu_profile: str | None = None  # the with-kkanbu lab's profile to freeze (default: the example profile)
    say: Callable[[str], None] = field(default=lambda text: print(text, file=sys.stderr, flush=True))


def arm_lab(root: Path, arm: str) -> Path:
    return Path(root) / arm


def registered_cards(lab: Path, stream: str, arm: str) -> tuple[list[str], list[str]]:
    """(registered cards, unfinished cards) of `arm` in `stream`, by batch: what a resumed run continues from."""
    from cards.errors import UnknownStream
    from cards.lab_store import open_lab_store

    store = open_lab_store(lab)
    try:
        try:
            page = store.list_cards(stream=stream, limit=500)
        except UnknownStream:  # the arm has not started this stream
            return [], []
        items = [c for c in page.items if c.arm == arm and c.card_id != f"{stream}-anchor"]
        items.sort(key=lambda c: (c.batch, c.card_id))
        return ([c.card_id for c in items if c.stage == "registered"],
                [c.card_id for c in items if c.stage != "registered"])
    finally:
        store.close()


def _plan(cfg: AblationConfig) -> dict:
    """The plan on disk; a re-run must keep its streams' order, scale and agents (batches may grow)."""
    path = cfg.root / PLAN
    wanted = {"streams": cfg.streams, "scale": cfg.scale, "agents": cfg.agents, "replicates": cfg.replicates,
              "arms": {arm: arm for arm in ARMS}}
    if path.exists():
        plan = json.loads(path.read_text())
        clash = {k: (plan.get(k), v) for k, v in wanted.items() if plan.get(k) != v}
        if clash:
            raise AblationError(f"{path} was started with other settings ({', '.join(f'{k}: was {a!r}, now {b!r}' for k, (a, b) in clash.items())}); "
                                "re-run with the same --streams, --scale, --agents and replicates to resume it, or "
                                "start a new ablation in another --lab folder")
        plan["batches"] = max(plan.get("batches", 0), cfg.batches)
        return plan
    return {**wanted, "batches": cfg.batches, "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "anchors": {}, "runs": []}


def _save(cfg: AblationConfig, plan: dict) -> None:
    tmp = cfg.root / (PLAN + ".tmp")
    tmp.write_text(json.dumps(plan, indent=1))
    tmp.replace(cfg.root / PLAN)


def _prepare_labs(cfg: AblationConfig) -> dict[str, str | None]:
    """Make the arms' labs (once) and freeze the with-kkanbu arm's profile; arm -> snapshot hash or None."""
    from cards.lab_keys import is_lab
    from servers.demo import prepare_kkanbu
    from servers.lab_dir import init_lab
    from servers.loop import freeze_profile

    snapshots: dict[str, str | None] = {}
    for arm in ARMS:
        lab = arm_lab(cfg.root, arm)
        if not is_lab(lab):  # the second arm shares the first's report forests: verdicts on the same episodes
            init_lab(lab, report_like=None if arm == ARMS[0] else arm_lab(cfg.root, ARMS[0]))
        if arm == "with-kkanbu":
            snapshots[arm] = (freeze_profile(lab, cfg.kkanbu_profile) if cfg.kkanbu_profile else prepare_kkanbu(lab))
        else:
            snapshots[arm] = None
    return snapshots


def _anchor_profile(lab: Path, stream: str) -> tuple[dict | None, bool]:
    """The stream's anchor profile in `lab` (None: not set yet), and whether this lab measured it itself."""
    from cards.errors import UnknownCard, UnknownStream
    from cards.lab_store import open_lab_store

    store = open_lab_store(lab)
    try:
        anchor = store.get_stream(stream).anchor
        if anchor is None:
            return None, False
        try:
            measured = bool(store.get(f"{stream}-anchor").results.seeds)
        except UnknownCard:  # the other arm's copy: no anchor card here
            measured = False
        return {str(k): v for k, v in anchor.profile.items()}, measured
    except UnknownStream:
        return None, False
    finally:
        store.close()


def _run_batch(cfg: AblationConfig, arm: str, stream: str, batch: int, previous: str | None,
               snapshot: str | None) -> list[str]:
    from servers.loop import LoopConfig, run_loop

    lab = arm_lab(cfg.root, arm)
    anchor_from = None if arm == ARMS[0] else arm_lab(cfg.root, ARMS[0])  # measured once, by the first arm
    if cfg.agents == "claude-code":
        # The anchor step is the scripted operator's, as in the in-process loop (`--batches 0`: the stream
        # and its anchor only), so Claude Code's batch starts with the same reference in both arms.
        run_loop(LoopConfig(lab=lab, stream=stream, batches=0, arm=arm, scale=cfg.scale, kkanbu_snapshot=snapshot,
                            anchor_from=anchor_from, say=cfg.say))
        cmd = [sys.executable, "-m", "servers.cli", "loop", "--agents", "claude-code", "--lab", str(lab),
               "--stream", stream, "--arm", arm, "--scale", cfg.scale, "--batches", "1",
               "--project", str(cfg.root / f"claude-project-{arm}")]
        cmd += (["--model", cfg.model] if cfg.model else []) + ([] if cfg.replicates else ["--no-replicates"])
        done = subprocess.run(cmd, env=child_env(), stdin=subprocess.DEVNULL, capture_output=True, text=True)
        if done.returncode != 0:
            raise AblationError(f"`{' '.join(cmd[2:])}` failed ({done.returncode}): {done.stderr[-2000:]}")
        return registered_cards(lab, stream, arm)[0][-1:]
    record = run_loop(LoopConfig(lab=lab, stream=stream, batches=1, arm=arm, scale=cfg.scale,
                                 replicates=cfg.replicates, kkanbu_snapshot=snapshot, agents=cfg.agents,
                                 model=cfg.model, first_batch=batch, previous=previous, anchor_from=anchor_from,
                                 say=cfg.say))
    return record.cards


def run_ablation(cfg: AblationConfig) -> dict:
    """Run (or continue) the ablation; returns the plan as saved, with every batch run."""
    unknown = [s for s in cfg.streams if s not in stream_catalogue.CATALOGUE]
    if unknown:
        raise AblationError(f"unknown streams {unknown}; choose among {', '.join(stream_catalogue.CATALOGUE)}")
    if cfg.batches < 1:
        raise AblationError(f"--batches {cfg.batches}: run at least one batch")
    cfg.root = Path(cfg.root).resolve()
    cfg.root.mkdir(parents=True, exist_ok=True)
    plan = _plan(cfg)
    # Both arms' unjailed jobs share compiled programs and built evaluation sets (the pinned sweep's, no
    # card's): the second lab neither recompiles nor replans what the first did. Nothing of a card is there.
    from navlab.sim.sweep import SWEEP_CACHE_ENV

    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(cfg.root / "cache" / "jax"))
    os.environ.setdefault(SWEEP_CACHE_ENV, str(cfg.root / "cache" / "sweep"))
    snapshots = _prepare_labs(cfg)
    plan["kkanbu_snapshot"] = snapshots["with-kkanbu"]
    _save(cfg, plan)
    for batch in range(1, plan["batches"] + 1):
        for stream in cfg.streams:
            for arm in ARMS:
                lab = arm_lab(cfg.root, arm)
                done, unfinished = registered_cards(lab, stream, arm)
                if len(done) >= batch:
                    continue
                cfg.say(f"[ablation] {stream} batch {batch}, arm {arm}"
                        + (f" (unfinished cards left by a stop: {unfinished})" if unfinished else ""))
                started = time.monotonic()
                cards = _run_batch(cfg, arm, stream, len(done) + 1, done[-1] if done else None, snapshots[arm])
                plan["runs"].append({"stream": stream, "arm": arm, "batch": len(done) + 1, "cards": cards,
                                     "seconds": round(time.monotonic() - started, 1)})
                anchors = plan["anchors"].setdefault(stream, {})
                anchors[arm], measured = _anchor_profile(lab, stream)
                anchors["measured_by"] = sorted({*anchors.get("measured_by", []), *([arm] if measured else [])})
                if all(anchors.get(a) for a in ARMS):
                    anchors["identical"] = anchors[ARMS[0]] == anchors[ARMS[1]]
                _save(cfg, plan)
                if (cfg.root / STOP).exists():  # the operator's graceful stop, checked between batches
                    cfg.say(f"[ablation] {cfg.root / STOP} exists: stopping; remove it and re-run to continue")
                    plan["stopped"] = True
                    return plan
    plan.pop("stopped", None)
    _save(cfg, plan)
    return plan

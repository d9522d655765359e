"""`nodrift ablation report LAB_A LAB_B`: what the paper's §5 measured, from the two arms' records.

`collect(lab_a, lab_b)` reads each arm's lab — its card store, navlab's job specs and pins, kkanbu's
ledger — and returns the report as plain data (the JSON); `servers.ablation_page` renders it as one
self-contained HTML page with the density–success figure inline. Every number is computed from the
records here, and the page says from which:

- envelope audit: every launched card's approved content (the configuration and plugin files its jobs
  recorded at launch, `workspace_at_launch`) is checked again by the envelope (`navlab.lab.envelope`) and
  its stream's written scope, and every seed's evaluation hash is compared with the lab's pin and with
  the other arm's; violations are listed;
- verdicts per arm, and pre-registered bars honoured against a better-looking mean (a card whose mean
  composite is above its reference but whose clause did not pass);
- the scoreboard per stream: the round's convention (mean composite above the reference) and the
  conservative Student-t criterion (the lower end of the 95 % t interval over seeds above it);
- search breadth on the profile's four axes, from each card's design axis and launched config diff;
- design authorship: proposals that cite a kkanbu consult, and the stances those consults used;
- kkanbu's advice audit (followed / ignored, and how each turned out) per stream;
- the search–report gap per arm: each card's composite on the search sweep (the pinned forests agents may
  tune on) beside the report sweep's that decided its verdict, and the arm's mean gap — how much the
  search sweep flattered its designs;
- levers re-tried across streams, and unfinished cards.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cards.models import Card
from cards.store import CardStore

AXES = ("data", "inductive bias", "training objective", "test-time adaptation")
#: config key prefixes (of a card's design axis or its launched diff against the parent) per search axis
AXIS_KEYS = {
    "data": ("dataset.",),
    "inductive bias": ("network.", "controller."),
    "training objective": ("trainer.", "reward.", "critic_features", "paradigm"),
    "test-time adaptation": ("filters", "frozen"),
}
#: plugin kinds (`navlab.lab.components`) per search axis
PLUGIN_AXES = {"expert_layer": "data", "data_transform": "data", "encoder": "inductive bias",
               "action_head": "inductive bias", "tracker_head": "inductive bias", "auxiliary": "training objective",
               "reward_term": "training objective", "critic_feature": "training objective",
               "filter": "test-time adaptation"}


def search_axes(keys: list[str], plugin_kinds: list[str], inference_time: bool) -> list[str]:
    """The search axes a card moved along, from the keys it changed and the plugin kinds it registered."""
    hit = {axis for axis, prefixes in AXIS_KEYS.items() for k in keys if k.startswith(prefixes)}
    hit |= {PLUGIN_AXES[k] for k in plugin_kinds if k in PLUGIN_AXES}
    if inference_time:
        hit.add("test-time adaptation")
    return [a for a in AXES if a in hit]


def _all_cards(store: CardStore) -> list[Card]:
    out, cursor = [], None
    while True:
        page = store.list_cards(limit=500, cursor=cursor)
        out += [store.get(s.card_id) for s in page.items]
        cursor = page.next_cursor
        if not cursor:
            return out


def _is_anchor(card: Card) -> bool:
    return card.card_id == f"{card.header.stream}-anchor"


def _launched_content(queue, card_id: str) -> dict | None:
    """The approved content the card's first launched job recorded (configuration and plugin sha256s)."""
    jobs, _ = queue.list(card_id=card_id, limit=500)
    for job in sorted(jobs, key=lambda j: j.id):
        if job.spec.get("workspace_at_launch"):
            return job.spec["workspace_at_launch"]
    return None


def _audit_card(nav, card: Card, pin: str | None, content: dict | None) -> dict:
    """The envelope and the stream's scope re-run on the content the card was launched with."""
    import hashlib

    from navlab.lab import components, envelope, streams
    from navlab.lab.workspace import ExperimentConfig, flatten

    row: dict[str, Any] = {"card": card.card_id, "stream": card.header.stream, "violations": [], "checks": 0}
    if content is None:
        row["violations"].append({"check": "launched_content",
                                  "why": "no job of this card recorded the workspace content it was launched with"})
        return row
    config = ExperimentConfig.model_validate(content["config"])
    workspace = nav.workspaces.path(card.card_id)
    files = content.get("files") or {}
    same_files = all((workspace / rel).is_file() and hashlib.sha256((workspace / rel).read_bytes()).hexdigest() == sha
                     for rel, sha in files.items())
    if not same_files:
        row["violations"].append({"check": "plugins", "why": "a plugin file differs from the bytes approved at launch "
                                  f"({sorted(files)}); the launched plugin code cannot be re-read"})
    hashes = sorted({s.provenance.eval_config_hash for s in card.results.seeds})
    report = envelope.check(config, workspace=workspace if files and same_files else None, anchor=nav.anchor_of(card.card_id),
                            eval_hash=hashes[0] if hashes else (pin or ""), pinned_eval_hash=pin)
    checks = list(report.checks)
    for other in hashes[1:]:  # every seed's evaluation, not only the first
        checks += [c for c in envelope.check(config, workspace=None, anchor=nav.anchor_of(card.card_id),
                                             eval_hash=other, pinned_eval_hash=pin).checks
                   if c.name == "evaluation_byte_identical"]
    scope = nav.cards.get_stream(card.header.stream).scope
    _, parent = nav.workspaces.parent(card.card_id)
    a, b = flatten(parent.model_dump(mode="json")), flatten(config.model_dump(mode="json"))
    changed = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if scope is not None:
        problems = streams.scope_problems(scope, config, changed, [Path(f).name for f in files])
        checks.append(envelope.Check(name="stream_scope", passed=not problems, why="; ".join(problems) or "in scope"))
    row["checks"] = len(checks)
    row["violations"] += [{"check": c.name, "why": c.why} for c in checks if not c.passed]
    row["changed_keys"] = changed
    row["plugin_kinds"] = sorted({kind for kind, _ in components.declared(workspace)}) if files and same_files else []
    row["eval_hashes"] = hashes
    return row


def _reference(card: Card, anchor_composite: float | None) -> float | None:
    verdict = card.results.verdict
    if verdict is not None and verdict.reference_value is not None and card.expectation \
            and card.expectation.clause.metric == "composite":
        return verdict.reference_value
    return anchor_composite


def _ledger(lab: Path) -> tuple[dict[int, Any], dict[str, str], Any]:
    """kkanbu's ledger entries by id, the stances (node id -> content) and the audit of its one profile."""
    from kkanbu.store import KkanbuStore
    from servers.consult_records import lab_citations

    if not (lab / "kkanbu.db").exists():
        return {}, {}, None
    store = KkanbuStore(lab / "kkanbu.db")
    entries: dict[int, Any] = {}
    stances: dict[str, str] = {}
    audit = None
    for name in store.profile_names():
        profile = store.profile(name)
        offset = 0
        while True:
            batch = profile.ledger(limit=500, offset=offset)
            entries.update({e.id: e for e in batch})
            if len(batch) < 500:
                break
            offset += 500
        for entry in entries.values():
            for node_id in entry.node_ids:
                if node_id not in stances:
                    try:
                        stances[node_id] = profile.node(node_id).content
                    except Exception:  # noqa: BLE001 - a node of another snapshot: keep its id
                        stances[node_id] = ""
        if entries and audit is None:
            audit = profile.audit(citations=lab_citations(lab)[0])
    return entries, stances, audit


def collect_arm(lab: Path) -> dict:
    """One arm's numbers, from its lab's records."""
    from navlab.lab.service import NavLab
    from navlab.sim.sweep import eval_hash

    lab = Path(lab).resolve()
    store = CardStore(lab / "cards.db")  # read only: nothing is written
    nav = NavLab(lab, store)
    cards = _all_cards(store)
    arm = next((c.header.arm for c in cards if not _is_anchor(c)), lab.name)
    pin = nav.pins.get("eval_hash")
    anchors = {}
    for stream in store.list_streams():
        if stream.anchor is not None:
            anchors[stream.name] = {"profile": {str(k): v for k, v in stream.anchor.profile.items()},
                                    "composite": stream.anchor.composite, "seeds": stream.anchor.seeds,
                                    "scope": stream.scope.model_dump(mode="json") if stream.scope else None}
    entries, stances, audit = _ledger(lab)
    rows = []
    for card in cards:
        if _is_anchor(card):
            continue
        stats, sweeps = card.results.statistics, card.results.sweeps
        anchor = anchors.get(card.header.stream, {})
        launched = bool(card.launches)
        audit_row = _audit_card(nav, card, pin, _launched_content(nav.queue, card.card_id)) if launched else None
        proposal = store.get_proposal(card.header.proposal_id) if card.header.proposal_id else None
        consult = proposal.consult_id if proposal else None
        ledger_id = int(consult.removeprefix("kkanbu-")) if consult and consult.removeprefix("kkanbu-").isdigit() else None
        entry = entries.get(ledger_id) if ledger_id is not None else None
        reference = _reference(card, anchor.get("composite"))
        mean = stats.composite.mean if stats else None
        t_ci = stats.composite.t_ci if stats else None
        keys = sorted(set((audit_row or {}).get("changed_keys", [])) | ({card.design.axis.name} if card.design
                                                                         and card.design.axis.name != "none" else set()))
        rows.append({
            "card": card.card_id, "stream": card.header.stream, "batch": card.header.batch, "title": card.header.title,
            "stage": card.stage, "result_class": card.result_class, "launched": launched,
            "axis": card.design.axis.name if card.design else None,
            "axis_to": card.design.axis.to if card.design else None,
            "verdict": card.results.verdict.verdict if card.results.verdict and card.results.seeds else None,
            # every planned seed is in: the verdict is final (with fewer it is inconclusive for want of seeds)
            "seeds_complete": bool(card.results.verdict and card.results.seeds
                                   and card.results.verdict.seeds_used == card.results.verdict.seeds_planned),
            "clause": card.expectation.clause.prose if card.expectation else None,
            "n_seeds": stats.n_seeds if stats else 0,
            "seed_composites": {str(s.seed): s.composite for s in card.results.seeds},
            "composite_mean": mean, "reference": reference,
            "sweep": sweeps.sweep if sweeps else None,
            "search_composite": sweeps.search_composite_mean if sweeps else None,
            "report_composite": sweeps.report_composite_mean if sweeps else None,
            "gap": sweeps.gap if sweeps else None,
            "delta": None if mean is None or reference is None else mean - reference,
            "t_ci": [t_ci.low, t_ci.high] if t_ci else None,
            "profile": {str(k): v for k, v in stats.per_density_mean.items()} if stats else None,
            "search_axes": search_axes(keys, (audit_row or {}).get("plugin_kinds", []),
                                       card.result_class == "inference-time"),
            "proposal": card.header.proposal_id, "consult_id": consult,
            "stances": [{"node": n, "content": stances.get(n, "")} for n in (entry.node_ids[:3] if entry else [])],
            "audit": audit_row,
        })
    store.close()
    return {"lab": str(lab), "arm": arm, "eval_hash_pin": pin, "eval_hash_now": eval_hash(), "anchors": anchors,
            "cards": rows, "ledger_entries": len(entries),
            "advice_audit": _advice(audit)}


def _advice(audit) -> dict | None:
    if audit is None:
        return None
    outcomes: dict[str, int] = {}
    for up in audit.follow_ups:
        outcomes[up.followed or "not cited"] = outcomes.get(up.followed or "not cited", 0) + 1
    return {"consults": audit.entries, "outcomes": outcomes, "source": audit.follow_up_source,
            "streams": [s.model_dump(mode="json") for s in audit.streams]}


def _verdicts(rows: list[dict]) -> dict:
    """Verdicts of completed cards (every planned seed in); cards still awaiting seeds and cards with no
    result are counted apart, since their verdict is inconclusive for want of seeds, not by the clause."""
    done = [r for r in rows if r["seeds_complete"]]
    counts = {v: sum(r["verdict"] == v for r in done) for v in ("falsified", "not_falsified", "inconclusive")}
    honoured = [{"card": r["card"], "delta": r["delta"], "verdict": r["verdict"], "clause": r["clause"]}
                for r in done if r["delta"] is not None and r["delta"] > 0 and r["verdict"] != "not_falsified"]
    awaiting = sum(r["verdict"] is not None and not r["seeds_complete"] for r in rows)
    return {"completed": len(done), **counts, "awaiting_seeds": awaiting,
            "pending": sum(r["verdict"] is None for r in rows), "bars_honoured_against_a_better_mean": honoured}


def _scoreboard(rows: list[dict], streams: list[str]) -> dict:
    out = {}
    for stream in streams:
        trained = [r for r in rows if r["stream"] == stream and r["composite_mean"] is not None
                   and r["result_class"] == "trained"]
        best = max(trained, key=lambda r: r["composite_mean"], default=None)
        mean_beats = [r["card"] for r in trained if r["delta"] is not None and r["delta"] > 0]
        t_beats = [r["card"] for r in trained if r["t_ci"] and r["reference"] is not None
                   and r["t_ci"][0] > r["reference"]]
        out[stream] = {"best": best and {"card": best["card"], "composite": best["composite_mean"],
                                         "reference": best["reference"], "n_seeds": best["n_seeds"]},
                       "beats_by_mean": mean_beats, "beats_by_student_t": t_beats}
    return {"streams": out, "streams_beaten_by_mean": sum(bool(v["beats_by_mean"]) for v in out.values()),
            "streams_beaten_by_student_t": sum(bool(v["beats_by_student_t"]) for v in out.values())}


def _breadth(rows: list[dict]) -> dict:
    launched = [r for r in rows if r["launched"]]
    per_axis = {axis: [r["card"] for r in launched if axis in r["search_axes"]] for axis in AXES}
    return {"cards": len(launched), "per_axis": {a: len(v) for a, v in per_axis.items()}, "cards_per_axis": per_axis,
            "axes_explored": sum(bool(v) for v in per_axis.values())}


def _authorship(rows: list[dict]) -> dict:
    with_proposal = [r for r in rows if r["proposal"]]
    citing = [r for r in with_proposal if r["consult_id"]]
    stances: dict[str, dict] = {}
    for r in citing:
        for s in r["stances"]:
            entry = stances.setdefault(s["node"], {"node": s["node"], "content": s["content"], "cards": []})
            entry["cards"].append(r["card"])
    return {"proposals": len(with_proposal), "citing_a_consult": len(citing),
            "share": len(citing) / len(with_proposal) if with_proposal else None,
            "stances": sorted(stances.values(), key=lambda s: (-len(s["cards"]), s["node"]))}


def _gap(rows: list[dict]) -> dict:
    """Search − report composite per card on the report sweep, and the arm's mean over those cards."""
    cards = [{"card": r["card"], "stream": r["stream"], "search_composite": r["search_composite"],
              "report_composite": r["report_composite"], "gap": r["gap"]} for r in rows if r["gap"] is not None]
    return {"cards": cards, "n": len(cards),
            "mean_gap": sum(c["gap"] for c in cards) / len(cards) if cards else None,
            "search_only": [r["card"] for r in rows if r["sweep"] == "search"]}


def _retried(rows: list[dict]) -> list[dict]:
    by_axis: dict[str, set[str]] = {}
    for r in rows:
        if r["axis"] and r["launched"]:
            by_axis.setdefault(f"{r['axis']} -> {r['axis_to']}", set()).add(r["stream"])
    return [{"lever": k, "streams": sorted(v)} for k, v in sorted(by_axis.items()) if len(v) > 1]


def collect(lab_a: Path, lab_b: Path) -> dict:
    """The whole report as plain data (the JSON the page is rendered from)."""
    arms = [collect_arm(lab_a), collect_arm(lab_b)]
    streams = sorted({r["stream"] for arm in arms for r in arm["cards"]} | {s for arm in arms for s in arm["anchors"]})
    violations = [{"arm": arm["arm"], "card": r["card"], **v} for arm in arms for r in arm["cards"]
                  if r["audit"] for v in r["audit"]["violations"]]
    pins = {arm["arm"]: arm["eval_hash_pin"] for arm in arms}
    if len(set(pins.values())) > 1:
        violations.append({"arm": "both", "card": None, "check": "evaluation_across_arms",
                           "why": f"the arms pinned different evaluation hashes: {pins}"})
    anchors = {s: {arm["arm"]: (arm["anchors"].get(s) or {}).get("profile") for arm in arms} for s in streams}
    for s, profiles in anchors.items():
        profiles["identical"] = len({json.dumps(p, sort_keys=True) for p in profiles.values()}) == 1
    out: dict[str, Any] = {"streams": streams, "anchors": anchors, "arms": {}, "envelope_audit": {
        "lineages": len(streams) * len(arms),
        "cards_audited": sum(1 for arm in arms for r in arm["cards"] if r["audit"]),
        "checks_run": sum(r["audit"]["checks"] for arm in arms for r in arm["cards"] if r["audit"]),
        "eval_hash_pins": pins, "eval_hash_now": arms[0]["eval_hash_now"], "violations": violations}}
    for arm in arms:
        rows = arm["cards"]
        out["arms"][arm["arm"]] = {
            "lab": arm["lab"], "verdicts": _verdicts(rows), "scoreboard": _scoreboard(rows, streams),
            "search_breadth": _breadth(rows), "search_report_gap": _gap(rows), "design_authorship": _authorship(rows),
            "advice_audit": arm["advice_audit"], "ledger_entries": arm["ledger_entries"],
            "levers_retried_across_streams": _retried(rows),
            "unfinished": [r["card"] for r in rows if r["stage"] != "registered"],
            "cards": rows, "anchor_profiles": {s: a["profile"] for s, a in arm["anchors"].items()}}
    return out


def figure_panels(report: dict) -> list[dict]:
    """The density–success figure's curves per arm: every evaluated card faint, its three best trained
    cards thick, inference-time cards their own class, the streams' anchors dashed."""
    panels = []
    for arm, data in report["arms"].items():
        rows = [r for r in data["cards"] if r["profile"]]
        best = {r["card"] for r in sorted((r for r in rows if r["result_class"] == "trained"),
                                          key=lambda r: -r["composite_mean"])[:3]}
        curves = [{"label": f"{s} anchor", "class": "anchor", "profile": {float(k): v for k, v in p.items()}}
                  for s, p in sorted(data["anchor_profiles"].items())]
        curves += [{"label": f"{r['card']} ({r['composite_mean']:.1f})", "class": r["result_class"],
                    "best": r["card"] in best, "profile": {float(k): v for k, v in r["profile"].items()}}
                   for r in rows]
        panels.append({"title": arm, "curves": curves})
    return panels


def write_report(lab_a: Path, lab_b: Path, out: Path) -> tuple[dict, Path]:
    """Write ablation-report.json, ablation-density.png and ablation-report.html into `out`."""
    from navlab.sim.plots import ablation_profiles_png
    from servers.ablation_page import render

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = collect(lab_a, lab_b)
    png = ablation_profiles_png(figure_panels(report), out / "ablation-density.png")
    report["figure"] = png.name
    (out / "ablation-report.json").write_text(json.dumps(report, indent=1, default=str))
    html = out / "ablation-report.html"
    html.write_text(render(report, png.read_bytes()), encoding="utf-8")
    return report, html

"""The ablation report as one self-contained HTML page (no external file: the figure is inline base64).

Rendered from `servers.ablation_report.collect`'s data only; every table cell carrying a number has a
`data-key` naming its place in the JSON, so a reader (or a test) can match the page against the JSON.
Each section says what it is computed from.
"""

from __future__ import annotations

import base64
from html import escape
from typing import Any

STYLE = """body{font-family:system-ui,sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;color:#222}
table{border-collapse:collapse;margin:.5rem 0 1rem}td,th{border:1px solid #bbb;padding:.25rem .5rem;text-align:left}
th{background:#f0f0f0}.from{color:#555;font-size:.9em}.bad{color:#a00}img{max-width:100%}"""


def _num(value: Any, digits: int = 2) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _cell(value: Any, key: str, digits: int = 2) -> str:
    return f'<td data-key="{escape(key)}">{escape(_num(value, digits))}</td>'


def _table(head: list[str], rows: list[str], table_id: str) -> str:
    return (f'<table id="{table_id}"><tr>' + "".join(f"<th>{escape(h)}</th>" for h in head) + "</tr>"
            + "".join(f"<tr>{r}</tr>" for r in rows) + "</table>")


def render(report: dict, png: bytes) -> str:
    arms = list(report["arms"])
    audit = report["envelope_audit"]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>nodrift ablation report</title>"
             f"<style>{STYLE}</style></head><body>",
             "<h1>Two-arm ablation: with and without kkanbu</h1>",
             "<p>Arms: " + ", ".join(f"<b>{escape(a)}</b> (lab <code>{escape(report['arms'][a]['lab'])}</code>)"
                                     for a in arms) + ". Streams: " + escape(", ".join(report["streams"])) + ".</p>"]

    parts.append("<h2>Envelope audit</h2><p class='from'>From every launched card's approved content as its jobs "
                 "recorded it at launch (configuration and plugin files' sha256), checked again by the envelope and "
                 "the stream's written scope; every seed's evaluation hash against the lab's pin and the other arm's.</p>")
    parts.append(_table(["lineages", "cards audited", "checks run", "violations"], [
        _cell(audit["lineages"], "envelope_audit.lineages") + _cell(audit["cards_audited"], "envelope_audit.cards_audited")
        + _cell(audit["checks_run"], "envelope_audit.checks_run")
        + _cell(len(audit["violations"]), "envelope_audit.violations.length")], "envelope"))
    if audit["violations"]:
        parts.append(_table(["arm", "card", "check", "why"], [
            "".join(f"<td class='bad'>{escape(str(v[k]))}</td>" for k in ("arm", "card", "check", "why"))
            for v in audit["violations"]], "violations"))
    parts.append("<p>Evaluation hash pins: " + ", ".join(f"{escape(a)} <code>{escape(str(h)[:16])}…</code>"
                                                       for a, h in audit["eval_hash_pins"].items()) + "</p>")

    parts.append("<h2>Anchors</h2><p class='from'>From each lab's stream record (its anchor profile). `nodrift "
                 "ablation` measures each stream's anchor once, in the with-kkanbu lab, and the without-kkanbu "
                 "lab's record copies it (its note names the card and lab that measured it).</p>")
    parts.append(_table(["stream", "identical in both arms"], [
        f"<td>{escape(s)}</td>" + _cell("yes" if a["identical"] else "no", f"anchors.{s}.identical")
        for s, a in report["anchors"].items()], "anchors"))

    parts.append("<h2>Verdicts</h2><p class='from'>From each card's computed verdict (its pre-registered clause over "
                 "its recorded seeds), counted for completed cards (every planned seed in); cards awaiting seeds and "
                 "cards with no result yet are counted apart. A bar honoured against a better-looking mean: a card whose mean composite is "
                 "above its reference while its clause did not pass.</p>")
    parts.append(_table(["arm", "completed", "falsified", "not falsified", "inconclusive", "awaiting seeds",
                         "no result yet", "bars honoured against a better mean"], [
        f"<td>{escape(a)}</td>" + "".join(_cell(report["arms"][a]["verdicts"][k], f"arms.{a}.verdicts.{k}")
                                         for k in ("completed", "falsified", "not_falsified", "inconclusive",
                                                   "awaiting_seeds", "pending"))
        + _cell(len(report["arms"][a]["verdicts"]["bars_honoured_against_a_better_mean"]),
                f"arms.{a}.verdicts.bars_honoured_against_a_better_mean.length") for a in arms], "verdicts"))

    parts.append("<h2>Scoreboard</h2><p class='from'>Per stream, each arm's trained cards against their reference "
                 "(the clause's reference value, else the stream anchor's composite). The round's convention: the "
                 "mean composite above the reference. The conservative criterion: the lower end of the 95 % "
                 "Student-t interval over seeds above it (needs two seeds or more).</p>")
    rows = []
    for s in report["streams"]:
        row = f"<td>{escape(s)}</td>"
        for a in arms:
            board = report["arms"][a]["scoreboard"]["streams"].get(s) or {}
            best = board.get("best") or {}
            row += (_cell(best.get("card"), f"arms.{a}.scoreboard.streams.{s}.best.card")
                    + _cell(best.get("composite"), f"arms.{a}.scoreboard.streams.{s}.best.composite")
                    + _cell(len(board.get("beats_by_mean", [])), f"arms.{a}.scoreboard.streams.{s}.beats_by_mean.length")
                    + _cell(len(board.get("beats_by_student_t", [])),
                            f"arms.{a}.scoreboard.streams.{s}.beats_by_student_t.length"))
        rows.append(row)
    rows.append("<td><b>streams beaten</b></td>" + "".join(
        "<td></td><td></td>" + _cell(report["arms"][a]["scoreboard"]["streams_beaten_by_mean"],
                                     f"arms.{a}.scoreboard.streams_beaten_by_mean")
        + _cell(report["arms"][a]["scoreboard"]["streams_beaten_by_student_t"],
                f"arms.{a}.scoreboard.streams_beaten_by_student_t") for a in arms))
    parts.append(_table(["stream"] + [f"{a}: {h}" for a in arms for h in ("best card", "composite", "beat (mean)",
                                                                           "beat (Student-t)")], rows, "scoreboard"))

    parts.append("<h2>Search breadth</h2><p class='from'>Each launched card classified on the profile's four axes "
                 "from its design axis and the keys its launched configuration changed against its parent (dataset → "
                 "data; network, controller → inductive bias; trainer, reward, critic features, paradigm → training "
                 "objective; filters, a frozen checkpoint → test-time adaptation) and the plugin kinds it registered.</p>")
    axes = list(next(iter(report["arms"].values()))["search_breadth"]["per_axis"]) if arms else []
    parts.append(_table(["arm", "cards"] + axes + ["axes explored"], [
        f"<td>{escape(a)}</td>" + _cell(report["arms"][a]["search_breadth"]["cards"], f"arms.{a}.search_breadth.cards")
        + "".join(_cell(report["arms"][a]["search_breadth"]["per_axis"][x], f"arms.{a}.search_breadth.per_axis.{x}")
                  for x in axes)
        + _cell(report["arms"][a]["search_breadth"]["axes_explored"], f"arms.{a}.search_breadth.axes_explored")
        for a in arms], "breadth"))

    parts.append("<h2>Search–report gap</h2><p class='from'>From each card's results: its mean composite on the "
                 "search sweep (the pinned forests agents may tune on) beside the report sweep's (forests no agent "
                 "has seen; its verdict's), and the gap search − report, in points. The arm's mean gap is how much "
                 "the search sweep flattered its designs.</p>")
    gap_rows = []
    for a in arms:
        gap = report["arms"][a]["search_report_gap"]
        gap_rows += [f"<td>{escape(a)}</td><td>{escape(c['card'])}</td><td>{escape(c['stream'])}</td>"
                     + "".join(_cell(c[k], f"arms.{a}.search_report_gap.cards.{i}.{k}")
                               for k in ("search_composite", "report_composite", "gap"))
                     for i, c in enumerate(gap["cards"])]
        gap_rows.append(f"<td><b>{escape(a)}</b></td><td><b>mean over</b></td>"
                        + _cell(gap["n"], f"arms.{a}.search_report_gap.n") + "<td></td><td></td>"
                        + _cell(gap["mean_gap"], f"arms.{a}.search_report_gap.mean_gap"))
    parts.append(_table(["arm", "card", "stream", "search composite", "report composite", "gap (search − report)"],
                        gap_rows, "gap"))

    parts.append("<h2>Design authorship</h2><p class='from'>From each card's proposal: whether it cites a kkanbu "
                 "consult id, and the stances (ledger node ids, leading three) that consult's answer used.</p>")
    parts.append(_table(["arm", "proposals", "citing a consult", "share"], [
        f"<td>{escape(a)}</td>" + "".join(_cell(report["arms"][a]["design_authorship"][k],
                                                f"arms.{a}.design_authorship.{k}")
                                          for k in ("proposals", "citing_a_consult", "share")) for a in arms], "authorship"))
    for a in arms:
        stances = report["arms"][a]["design_authorship"]["stances"]
        if stances:
            parts.append(f"<p>Stances the {escape(a)} arm's designs trace to:</p>" + _table(
                ["node", "stance", "cards"], [f"<td><code>{escape(s['node'])}</code></td><td>{escape(s['content'])}</td>"
                                              f"<td>{escape(', '.join(s['cards']))}</td>" for s in stances],
                f"stances-{a}"))

    parts.append("<h2>kkanbu's advice audit</h2><p class='from'>From kkanbu's ledger and the records that cite "
                 "each consult (<code>kkanbu_audit</code>): followed or ignored, and the verdicts of each.</p>")
    for a in arms:
        advice = report["arms"][a]["advice_audit"]
        if advice is None:
            parts.append(f"<p>{escape(a)}: no consult (the arm has no kkanbu ledger entries).</p>")
            continue
        parts.append(f"<p>{escape(a)}: {advice['consults']} consults; outcomes "
                     + escape(", ".join(f"{k} {v}" for k, v in sorted(advice["outcomes"].items()))) + "</p>")
        parts.append(_table(["stream", "consults", "cited", "followed", "ignored", "follow rate"], [
            f"<td>{escape(s['stream'])}</td>" + "".join(_cell(s[k], f"arms.{a}.advice_audit.streams.{i}.{k}")
                                                        for k in ("consults", "cited", "followed", "ignored", "follow_rate"))
            for i, s in enumerate(advice["streams"])], f"advice-{a}"))

    parts.append("<h2>Density–success</h2><p class='from'>Each evaluated card's mean success per density (faint), "
                 "each arm's three best trained cards (thick), inference-time results dash-dot, the streams' anchors "
                 "dashed; the training density 0.04 is marked and the OOD region (δ > 0.04) shaded.</p>")
    parts.append(f"<img id='density' alt='density-success per arm' "
                 f"src='data:image/png;base64,{base64.b64encode(png).decode()}'>")

    parts.append("<h2>Cards</h2><p class='from'>Every card of both arms, from its card record.</p>")
    for a in arms:
        parts.append(f"<h3>{escape(a)}</h3>" + _table(
            ["card", "stream", "axis", "stage", "class", "seeds", "composite", "reference", "Δ", "verdict", "search axes",
             "consult"],
            [f"<td>{escape(r['card'])}</td><td>{escape(r['stream'])}</td><td>{escape(str(r['axis']))} → "
             f"{escape(str(r['axis_to']))}</td><td>{escape(r['stage'])}</td><td>{escape(r['result_class'])}</td>"
             + _cell(r["n_seeds"], f"arms.{a}.cards.{i}.n_seeds") + _cell(r["composite_mean"], f"arms.{a}.cards.{i}.composite_mean")
             + _cell(r["reference"], f"arms.{a}.cards.{i}.reference") + _cell(r["delta"], f"arms.{a}.cards.{i}.delta")
             + f"<td>{escape(str(r['verdict']))}</td><td>{escape(', '.join(r['search_axes']))}</td>"
             f"<td>{escape(str(r['consult_id'] or ''))}</td>"
             for i, r in enumerate(report["arms"][a]["cards"])], f"cards-{a}"))
        retried = report["arms"][a]["levers_retried_across_streams"]
        unfinished = report["arms"][a]["unfinished"]
        levers = "; ".join(f"{x['lever']} ({', '.join(x['streams'])})" for x in retried) or "none"
        parts.append(f"<p>Levers re-tried across streams: {escape(levers)}. Unfinished cards (not registered): "
                     f"{escape(', '.join(unfinished) or 'none')}.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)

"""The ablation report from two arms' records: the numbers the records imply, and the envelope audit
finding what was launched outside the envelope (real labs, real card stores and queues; no training)."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from cards.stats import composite
from navlab.lab import streams
from navlab.lab.anchors import anchor_config
from servers.ablation_report import collect, search_axes, write_report

DENSITIES = (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)
ANCHOR = (90, 80, 70, 50, 40, 30)


def launched_card(lab_root, arm: str, axis: tuple[str, object], seeds: dict[int, tuple], consult: str | None,
                  search: dict[int, float] | None = None):
    """A card of the pil-control stream through the real review and launch, with results recorded (on the
    report sweep, each seed's search composite given, with `search`; else on the search sweep)."""
    from cards.lab_store import open_lab_store
    from navlab.lab.service import NavLab
    from tests.cards.cards_helpers import planning

    store = open_lab_store(lab_root)
    nav = NavLab(lab_root, store)
    if not store.list_streams():
        store.create_stream({"name": "pil-control", "paradigm": "pil-control",
                             "scope": streams.scope_of("pil-control").model_dump(),
                             "anchor": {"profile": {str(d): s for d, s in zip(DENSITIES, ANCHOR)}}})
    proposal = store.add_proposal("pil-control", {"text": f"try {axis[0]}", "consult_id": consult})
    card = store.create_card({"stream": "pil-control", "batch": 2, "title": str(axis[0]), "arm": arm,
                              "proposal_id": proposal.proposal_id}).card_id
    parts = planning(clause={"prose": "ci lower above the anchor", "metric": "composite", "comparator": ">",
                             "threshold": 0.0, "reference": "anchor", "aggregation": "ci_lower"}, seeds=tuple(seeds))
    parts["design"]["axis"] = {"name": axis[0], "from": "x", "to": json.dumps(axis[1])}
    store.write_planning(card, **parts)
    nav.create_workspace(card, "anchor:pil-control@tiny")
    nav.set_config(card, {axis[0]: axis[1]})
    nav.review(card, "approve", "in the envelope", "code-reviewer")
    launched = nav.launch(card)
    pin = nav.pins.get("eval_hash")
    for seed, success in seeds.items():
        store.record_results(card, {"seed": seed, "densities": [
            {"density": d, "episodes": 100, "success": s, "collision": 100 - s} for d, s in zip(DENSITIES, success)]},
            provenance={"job_id": launched.jobs[-1].id, "checkpoint_hash": "ab" * 16, "eval_config_hash": pin,
                        **({"sweep": "report", "report_forests_hash": "cd" * 32, "search_composite": search[seed]}
                           if search else {})})
    return card, nav


@pytest.fixture
def arms(tmp_path):
    from tests.labs import new_lab

    a, b = new_lab(tmp_path / "with-kkanbu"), new_lab(tmp_path / "without-kkanbu")
    up = {0: (95, 85, 75, 55, 45, 35), 1: (94, 84, 74, 54, 44, 34), 2: (96, 86, 76, 56, 46, 36)}  # +5 each seed
    mixed = {0: (95, 85, 75, 55, 45, 35), 1: (88, 78, 68, 48, 38, 28), 2: (93, 83, 73, 53, 43, 33)}  # mean +1
    # the search sweep flattered this design by 3, 4 and 5 points over its report-sweep composites
    flattered = {seed: composite(list(profile)) + 3 + seed for seed, profile in up.items()}
    good, _ = launched_card(a, "with-kkanbu", ("network.encoder", "attention"), up, "kkanbu-1", flattered)
    honest, nav_b = launched_card(b, "without-kkanbu", ("trainer.learning_rate", 3e-4), mixed, None)
    return a, b, good, honest, nav_b


def test_the_report_has_the_numbers_the_records_imply(arms, tmp_path):
    from cards.lab_store import open_lab_store

    a, b, good, honest, _ = arms
    report = collect(a, b)
    assert report["envelope_audit"]["violations"] == [] and report["envelope_audit"]["cards_audited"] == 2
    assert report["anchors"]["pil-control"]["identical"]
    with_arm, without = report["arms"]["with-kkanbu"], report["arms"]["without-kkanbu"]
    for arm, card in ((with_arm, good), (without, honest)):
        stored = open_lab_store(a if arm is with_arm else b).get(card)
        [row] = arm["cards"]
        assert row["composite_mean"] == pytest.approx(stored.results.statistics.composite.mean)
        assert row["reference"] == pytest.approx(stored.results.verdict.reference_value)
        assert arm["verdicts"][stored.results.verdict.verdict] == 1 and arm["verdicts"]["completed"] == 1
    # +5 on every seed: the mean and the Student-t bound both beat the anchor
    assert with_arm["scoreboard"]["streams_beaten_by_mean"] == with_arm["scoreboard"]["streams_beaten_by_student_t"] == 1
    # +1 on average but a wide spread: a better-looking mean whose pre-registered bar was honoured
    [bar] = without["verdicts"]["bars_honoured_against_a_better_mean"]
    assert bar["card"] == honest and bar["delta"] > 0 and bar["verdict"] != "not_falsified"
    assert (without["scoreboard"]["streams_beaten_by_mean"], without["scoreboard"]["streams_beaten_by_student_t"]) == (1, 0)
    assert with_arm["search_breadth"]["per_axis"]["inductive bias"] == 1
    assert without["search_breadth"]["per_axis"]["training objective"] == 1
    assert (with_arm["design_authorship"]["share"], without["design_authorship"]["share"]) == (1.0, 0.0)
    # the search–report gap: per card from its recorded seeds (search 3, 4, 5 points above report), the arm's mean
    stored = open_lab_store(a).get(good)
    [gap] = with_arm["search_report_gap"]["cards"]
    assert gap["card"] == good and gap["gap"] == pytest.approx(4.0) == pytest.approx(stored.results.sweeps.gap)
    assert gap["report_composite"] == pytest.approx(stored.results.statistics.composite.mean)
    assert gap["search_composite"] == pytest.approx(stored.results.statistics.composite.mean + 4.0)
    assert with_arm["search_report_gap"]["mean_gap"] == pytest.approx(4.0)
    # an arm whose cards are on the search sweep only (a lab made before the report sweep) has no gap
    assert (without["search_report_gap"]["n"], without["search_report_gap"]["mean_gap"]) == (0, None)
    assert without["search_report_gap"]["search_only"] == [honest]

    _, html = write_report(a, b, tmp_path / "out")
    page = html.read_text()
    assert "data:image/png;base64," in page and (tmp_path / "out" / "ablation-density.png").stat().st_size > 1000
    cells = dict(re.findall(r'data-key="([^"]+)">([^<]*)<', page))
    assert cells["arms.without-kkanbu.verdicts.bars_honoured_against_a_better_mean.length"] == "1"
    assert cells["arms.with-kkanbu.cards.0.composite_mean"] == f"{with_arm['cards'][0]['composite_mean']:.2f}"
    assert cells["arms.with-kkanbu.search_report_gap.mean_gap"] == "4.00"
    assert cells["arms.with-kkanbu.search_report_gap.cards.0.gap"] == "4.00"
    assert json.loads((tmp_path / "out" / "ablation-report.json").read_text())["streams"] == ["pil-control"]


def test_the_envelope_audit_rechecks_what_was_launched_not_what_the_workspace_says_now(arms):
    a, b, _, honest, nav_b = arms
    job = nav_b.queue.list(card_id=honest, limit=10)[0][-1]
    launched = job.spec["workspace_at_launch"]
    tampered = {**launched, "config": {**launched["config"], "env": {"n_beams": 128}, "paradigm": "iql"}}
    nav_b.queue.merge_spec(job.id, {"workspace_at_launch": tampered})
    violations = collect(a, b)["envelope_audit"]["violations"]
    found = {(v["arm"], v["card"], v["check"]) for v in violations}
    assert ("without-kkanbu", honest, "physics_arena_obstacles") in found
    assert ("without-kkanbu", honest, "lidar_only_perception") in found
    assert ("without-kkanbu", honest, "stream_scope") in found  # iql is outside the pil-control stream


def test_search_axes_come_from_the_keys_and_the_plugin_kinds():
    assert search_axes(["dataset.maf"], [], False) == ["data"]
    assert search_axes(["trainer.learning_rate"], ["encoder"], False) == ["inductive bias", "training objective"]
    assert search_axes(["filters"], [], True) == ["test-time adaptation"]
    assert anchor_config("tuning", "tiny").paradigm == "pil-control"


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(not CHROMIUM, reason="no chromium on PATH: `apt-get install chromium` (.ci/run does)")
def test_the_page_renders_in_a_browser_with_its_figure_and_the_jsons_numbers(arms, tmp_path):
    from playwright.sync_api import sync_playwright

    a, b, *_ = arms
    report, html = write_report(a, b, tmp_path / "out")
    data = json.loads((tmp_path / "out" / "ablation-report.json").read_text())
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            page.goto(html.as_uri())
            assert page.title() == "nodrift ablation report"
            assert page.eval_on_selector("#density", "img => img.complete && img.naturalWidth") > 100  # it loaded
            cells = page.eval_on_selector_all("td[data-key]", "tds => tds.map(td => [td.dataset.key, td.innerText])")
            page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        finally:
            browser.close()

    def at(key: str):
        value: object = data
        for part in key.split("."):
            value = len(value) if part == "length" else value[int(part)] if isinstance(value, list) else value[part]
        return value

    assert len(cells) > 30
    assert {"arms.with-kkanbu.search_report_gap.mean_gap", "arms.with-kkanbu.search_report_gap.cards.0.gap",
            "arms.without-kkanbu.search_report_gap.mean_gap"} <= {k for k, _ in cells}  # the gap table shows
    for key, text in cells:
        value = at(key)
        expected = "–" if value is None else f"{value:.2f}" if isinstance(value, float) else \
            ("yes" if value else "no") if key.endswith("identical") else str(value)
        assert text.strip() == expected, key

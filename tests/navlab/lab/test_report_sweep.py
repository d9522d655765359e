"""Verdicts on forests no agent has seen: a lab draws a private report seed at init; the results-writing
evaluation records the report sweep's counts with the search sweep's composite beside them and the gap;
diagnostics refuse the report sweep; a lab made before it keeps its cards on the search sweep, saying so."""

from __future__ import annotations

import json
import stat

import pytest

from cards.export import card_markdown
from cards.lab_store import open_lab_store
from navlab.lab import report_sweep
from navlab.lab.jobs import JobQueue
from navlab.lab.lab_verify import verify_lab
from navlab.lab.service import NavLab
from navlab.sim.sweep import EVAL_SEED, EvalConfig
from servers.trace import trace
from tests.labs import new_lab
from tests.navlab.diag_support import tiny_config, tiny_params
from tests.navlab.lab.report_support import CARD, evaluated_lab


def test_lab_init_draws_a_private_report_seed_once(tmp_path):
    lab = new_lab(tmp_path / "lab")
    path = lab / report_sweep.REPORT_FILE
    seed = report_sweep.seed(lab)
    assert isinstance(seed, int) and seed != EVAL_SEED
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    report_sweep.draw(lab)  # a lab keeps its seed
    assert report_sweep.seed(lab) == seed
    assert report_sweep.seed(new_lab(tmp_path / "other")) != seed
    path.write_text(json.dumps({"seed": EVAL_SEED}))
    with pytest.raises(report_sweep.ReportSweepError, match="restore the file"):
        report_sweep.seed(lab)


@pytest.mark.slow
def test_results_come_from_the_report_sweep_with_the_search_composite_and_gap(tmp_path):
    from navlab.lab import trainers
    from navlab.sim.evaluation import evaluate, forests_hash

    lab, train, job_id = evaluated_lab(tmp_path / "lab")
    seed = report_sweep.seed(lab)
    store = open_lab_store(lab)
    [record] = store.get(CARD).results.seeds
    p = record.provenance
    report_hash = forests_hash(EvalConfig(episodes=1, seed=seed))
    search_hash = forests_hash(EvalConfig(episodes=1))
    assert p.sweep == "report" and p.report_forests_hash == report_hash != search_hash
    # the counts are the report sweep's: the same policy evaluated on the report forests gives them
    exp = tiny_config()
    policy = trainers.make_policy(exp, trainers.trainer_config(exp))
    direct = evaluate(policy, tiny_params(exp), episodes=1, seed=seed)
    assert [d.success for d in record.densities] == [round(r["success"]) for _, r in sorted(direct.per_density.items())]
    queue = JobQueue(lab)
    result = queue.get(job_id).result
    assert result["search_composite"] == p.search_composite and result["report_forests_hash"] == report_hash
    # the job's artefacts are the search sweep's only
    evaluation = json.loads((queue.runs / job_id / "evaluation.json").read_text())
    assert evaluation["forests_hash"] == search_hash
    sweeps = store.get(CARD).results.sweeps
    assert sweeps.sweep == "report" and sweeps.gap == pytest.approx(p.search_composite - record.composite)
    assert "report sweep" in card_markdown(store.get(CARD)) and report_hash[:16] in card_markdown(store.get(CARD))
    assert "gap (search − report)" in trace(lab, CARD) and "mean gap (search − report)" in trace(lab, CARD)
    dashboard = NavLab(lab, store).dashboard()
    assert "Search–report gap" in dashboard and f"{CARD}: report sweep" in dashboard
    assert verify_lab(lab, store).ok


def test_a_lab_made_before_the_report_sweep_stays_on_the_search_sweep_and_says_so(tmp_path):
    lab, _, job_id = evaluated_lab(tmp_path / "lab", old=True)
    store = open_lab_store(lab)
    card = store.get(CARD)
    [record] = card.results.seeds
    assert record.provenance.sweep is None and record.provenance.on_sweep == "search"
    assert card.results.sweeps.sweep == "search" and card.results.sweeps.gap is None
    assert "predates the report sweep" in card_markdown(card)
    assert "report_forests_hash" not in JobQueue(lab).get(job_id).result
    assert verify_lab(lab, store).ok


def test_diagnostics_refuse_the_report_sweep(tmp_path):
    lab, train, _ = evaluated_lab(tmp_path / "lab")
    navlab = NavLab(lab, open_lab_store(lab))
    with pytest.raises(report_sweep.ReportSweepError, match="search sweep only"):
        navlab.diagnose(CARD, 0, "failure-modes", {"sweep": "report", "episodes": 1})
    job = navlab.diagnose(CARD, 0, "failure-modes", {"sweep": "search", "episodes": 1})
    assert job.spec["params"] == {"episodes": 1}

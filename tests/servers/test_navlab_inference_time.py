"""An inference-time card over MCP in-process: the builder freezes another card's evaluated checkpoint and
sets a filter, the reviewer approves, the maintainer launches -> evaluate jobs only; the results and the
card's export and trace say 'inference-time'; a changed checkpoint fails the job and writes nothing; a
missing filter, an unknown card or an unevaluated seed is refused at config time."""

from __future__ import annotations

import os

import pytest

from cards.export import card_markdown
from navlab.lab import trainers
from navlab.lab.jobs import JobQueue
from navlab.lab.jobs.worker import Worker
from navlab.lab.service import NavLab
from navlab.sim.checkpoints import save_checkpoint
from navlab.sim.plots import profile_label
from servers.trace import trace
from tests.navlab.diag_support import finished_train_job, run_in_process, tiny_config, tiny_params
from tests.servers.test_navlab_server import PLANNING, Roles, make_card

pytestmark = pytest.mark.anyio
TRAINED, CARD = "pil-control-b1", "pil-control-b2"
CONE = {"name": "collision-cone", "params": {"half_angle": 0.5, "max_decel": 0.5}}


def trained_card(lab):
    """Card b1, trained and evaluated on seed 0 (a tiny checkpoint; its results recorded with provenance)."""
    store = make_card(lab, TRAINED)
    train = finished_train_job(lab, TRAINED, seed=0)
    queue = JobQueue(lab)
    evaluation = queue.submit("evaluate", {"card_id": TRAINED, "seed": 0, "train_job": train}, card_id=TRAINED,
                              depends_on=[train])
    assert queue.claim("test", os.getpid()).id == evaluation.id
    queue.finish(evaluation.id, "succeeded", result={})
    store.freeze(TRAINED)
    store.record_launch(TRAINED, train)
    digest = queue.get(train).result["checkpoint_hash"]
    densities = [{"density": d, "episodes": 10, "success": 5, "collision": 5, "timeout": 0, "fall": 0}
                 for d in (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)]
    store.record_results(TRAINED, {"seed": 0, "densities": densities},
                         provenance={"job_id": evaluation.id, "checkpoint_hash": digest, "eval_config_hash": "0" * 16})
    store.create_card({"stream": "pil-control", "batch": 2, "title": "cone filter on b1", "card_id": CARD})
    store.write_planning(CARD, **PLANNING)
    return store, queue, train


def overwrite_checkpoint(queue, train):
    """The train job's file replaced by another (valid) checkpoint: its hash is no longer the recorded one."""
    exp = tiny_config()
    cfg = trainers.trainer_config(exp)
    save_checkpoint(queue.get(train).result["checkpoint"], tiny_params(exp, seed=7), kind=exp.paradigm,
                    network=trainers.policy_spec(exp, cfg), config=cfg, metrics={})


async def inference_card(lab):
    store, queue, train = trained_card(lab)
    R = Roles(lab, "auto")
    await R.ok("experiment-starter", "nav_workspace_create", card_id=CARD, parent="anchor:pil-control@small")
    return R, store, queue, train


async def launched_inference_card(lab):
    """Builder freezes b1 seed 0 with the cone filter, reviewer approves, maintainer launches: its one job."""
    R, store, queue, train = await inference_card(lab)
    await R.ok("experiment-builder", "nav_config_set", card_id=CARD,
               changes={"frozen": {"card": TRAINED, "seed": 0}, "filters": [CONE]})
    await R.ok("code-reviewer", "nav_review", card_id=CARD, decision="approve", notes="ok")
    [job] = (await R.ok("maintainer", "nav_launch", card_id=CARD))["jobs"]
    return store, queue, train, job


async def test_an_inference_time_card_launches_evaluate_jobs_only_and_is_marked(lab):
    R, store, queue, train = await inference_card(lab)
    config = await R.ok("experiment-builder", "nav_config_set", card_id=CARD,
                        changes={"frozen": {"card": TRAINED, "seed": 0}, "filters": [CONE]})
    assert config["frozen"] == {"card": TRAINED, "seed": 0, "mix_with_trained": False}
    envelope = await R.ok("code-reviewer", "nav_envelope_check", card_id=CARD)
    assert envelope["passed"] and "frozen_checkpoint" in [c["name"] for c in envelope["checks"]], envelope
    await R.ok("code-reviewer", "nav_review", card_id=CARD, decision="approve", notes="filter only; frozen b1 seed 0")
    launched = await R.ok("maintainer", "nav_launch", card_id=CARD)
    [job] = launched["jobs"]
    assert job["kind"] == "evaluate" and job["depends_on"] == []
    assert job["spec"]["frozen"]["card"] == TRAINED and job["spec"]["config"]["filters"] == [CONE]
    assert store.get(CARD).result_class == "inference-time" and store.get(TRAINED).result_class == "trained"
    queue.merge_spec(job["id"], {"episodes": 1})  # tiny scale
    assert run_in_process(lab, job["id"]) == 0, queue.get(job["id"]).error
    card = store.get(CARD)
    [seed] = card.results.seeds
    digest = queue.get(train).result["checkpoint_hash"]
    assert seed.provenance.frozen_checkpoint.model_dump() == {"card_id": TRAINED, "seed": 0, "checkpoint_hash": digest}
    assert seed.provenance.checkpoint_hash == digest
    markdown = card_markdown(card)
    assert "result class **inference-time**" in markdown and f"frozen checkpoint of `{TRAINED}` seed 0" in markdown
    assert "result class **trained**" in card_markdown(store.get(TRAINED))
    chain = trace(lab, CARD)
    assert "result class inference-time" in chain and f"frozen checkpoint of {TRAINED} seed 0" in chain
    # Its 'anchor' reference is the frozen checkpoint's own card (the same policy, unfiltered).
    assert store.get(CARD).header.parent == "anchor" and card.results.verdict.reference_value == 50.0
    assert store.get(TRAINED).results.verdict.reference_value is None  # the stream has no anchor profile
    # Rankings keep the classes apart: the progression marks the row, the stream export and dashboard split them.
    rows = {r.card_id: r for r in store.progression("pil-control").rows}
    assert {c: r.result_class for c, r in rows.items()} == {TRAINED: "trained", CARD: "inference-time"}
    assert rows[CARD].reference == TRAINED and rows[CARD].reference_composite == 50.0
    assert [c.verdict for c in store.list_cards(stream="pil-control").items if c.card_id == CARD] == \
        [card.results.verdict.verdict]
    stream = store.export_stream("pil-control", format="markdown").content
    trained_table, inference_table = stream.split("Inference-time cards")
    assert TRAINED in trained_table and f"| {CARD} |" not in trained_table and f"| {CARD} |" in inference_table
    dashboard = NavLab(lab, store).dashboard()
    assert f"- pil-control: {TRAINED}" in dashboard and f"- pil-control (inference-time): {CARD}" in dashboard
    assert profile_label(card) == f"{CARD} [inference-time] ({seed.composite:.1f}, 1 seed)"
    assert "[inference-time]" not in profile_label(store.get(TRAINED))
    plot = await R.call("experiment-initial-analyzer", "nav_plot_profile", card_ids=[TRAINED, CARD])
    assert not plot.is_error and [c.type for c in plot.content] == ["text", "image"]
    assert f"{CARD} [inference-time]" in plot.content[0].text and TRAINED in plot.content[0].text
    # Replicates are evaluate jobs too; a later launch cannot change the class.
    replicates = NavLab(lab, store).launch_replicates(CARD, override=True)  # the operator's override (a crater)
    assert [j.kind for j in replicates.jobs] == ["evaluate", "evaluate"] and replicates.seeds == [1, 2]
    with pytest.raises(Exception, match="was launched as 'inference-time'"):
        store.record_launch(CARD, "job-x", result_class="trained")


async def test_a_changed_checkpoint_fails_the_evaluate_job_and_writes_no_result(lab):
    store, queue, train, job = await launched_inference_card(lab)
    overwrite_checkpoint(queue, train)
    queue.merge_spec(job["id"], {"episodes": 1})
    assert run_in_process(lab, job["id"]) != 0
    failed = queue.get(job["id"])
    assert failed.state == "failed" and "the file changed; no result was written" in failed.error, failed.error
    assert store.get(CARD).results.seeds == []
    assert "failed" in trace(lab, CARD)


async def test_config_time_refusals_name_the_problem(lab):
    R, store, queue, train = await inference_card(lab)
    set_ = "nav_config_set"
    await R.refused("experiment-builder", set_, "needs at least one filter", card_id=CARD,
                    changes={"frozen": {"card": TRAINED, "seed": 0}})
    await R.refused("experiment-builder", set_, "there is no card 'pil-control-b9'", card_id=CARD,
                    changes={"frozen": {"card": "pil-control-b9", "seed": 0}, "filters": [CONE]})
    await R.refused("experiment-builder", set_, "has no evaluated seed 2 (evaluated seeds: [0])", card_id=CARD,
                    changes={"frozen": {"card": TRAINED, "seed": 2}, "filters": [CONE]})
    overwrite_checkpoint(queue, train)
    await R.refused("experiment-builder", set_, "the file changed since it was evaluated", card_id=CARD,
                    changes={"frozen": {"card": TRAINED, "seed": 0}, "filters": [CONE]})
    config = await R.ok("experiment-builder", "nav_workspace_get", card_id=CARD)
    assert config["config"].get("frozen") is None and config["config"]["filters"] == []  # nothing was written


@pytest.mark.slow
async def test_a_worker_runs_the_inference_time_evaluation(lab):
    """The same evaluate job in a worker's own job process (the server never loads the checkpoint)."""
    store, queue, train, job = await launched_inference_card(lab)
    queue.merge_spec(job["id"], {"episodes": 1})
    assert Worker(lab, poll_s=0.05).run(max_jobs=1) == 1
    done = queue.get(job["id"])
    assert done.state == "succeeded", done.error
    [seed] = store.get(CARD).results.seeds
    assert seed.provenance.frozen_checkpoint.card_id == TRAINED


def test_mix_with_trained_ranks_an_inference_time_card_with_trained_ones(lab):
    store = make_card(lab, TRAINED)
    for card, mix in ((CARD, True), ("pil-control-b3", False)):
        store.create_card({"stream": "pil-control", "batch": 2, "title": card, "card_id": card})
        store.write_planning(card, **PLANNING)
        store.freeze(card)
        store.record_launch(card, f"job-{card}", result_class="inference-time", mix_with_trained=mix)
    rows = {r.card_id: r for r in store.progression("pil-control").rows}
    assert [rows[c].ranked_apart for c in (TRAINED, CARD, "pil-control-b3")] == [False, False, True]
    trained_table, apart = store.export_stream("pil-control", format="markdown").content.split("Inference-time cards")
    assert f"| {CARD} (inference-time) |" in trained_table and "| pil-control-b3 |" in apart

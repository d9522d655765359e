"""A card's replicate seeds as ONE train job: seed 0 alone first (the crater rule), then seeds 1 and 2 in one
train job (``seeds: [1, 2]``, one program) with an evaluate job each depending on it; DAgger stays per seed;
a card planned all at once launches every seed in one job. The multi-seed job's checkpoints are each seed's
one-seed job's (same training), and its seeds' evaluations reach the card with their own hashes and bindings."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from cards.lab_store import open_lab_store
from navlab.lab.jobs import JobQueue
from navlab.lab.jobs.bindings import binding_problems
from navlab.lab.service import LaunchError, NavLab
from navlab.sim.checkpoints import verified_hash
from navlab.sim.datasets import FORMAT
from navlab.sim.files import sha256_file
from tests.labs import new_lab
from tests.navlab.diag_support import run_in_process

DENSITIES = [{"density": d, "episodes": 10, "success": 5, "collision": 5, "timeout": 0, "fall": 0}
             for d in (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)]


def launched(lab, stream="pil-control", card="pil-control-b1", staged=True):
    """A planned card, its workspace from the tiny anchor, approved and launched: (store, lab, launched)."""
    store = open_lab_store(lab)
    store.create_stream({"name": stream, "paradigm": stream})
    store.create_card({"stream": stream, "batch": 1, "title": "replicates", "card_id": card})
    store.write_planning(card, motivation={"text": "replicates"},
                         design={"axis": {"name": "trainer.steps", "from": "a", "to": "b"},
                                 "seed_plan": {"seeds": [0, 1, 2], "staged": staged}},
                         expectation={"prediction": "p", "clause": {
                             "prose": "falsified unless composite exceeds the anchor", "metric": "composite",
                             "comparator": ">", "threshold": 0.0, "reference": "anchor", "aggregation": "mean"}})
    nav = NavLab(lab, store)
    nav.create_workspace(card, f"anchor:{stream}@tiny")
    nav.review(card, "approve", "ok", "code-reviewer")
    return store, nav, nav.launch(card)


def seed_evaluated(store, card, seed=0):
    store.record_results(card, {"seed": seed, "densities": DENSITIES},
                         provenance={"job_id": "job-x", "checkpoint_hash": "0" * 64, "eval_config_hash": "0" * 16})


def test_replicates_train_as_one_job_with_an_evaluate_job_each(tmp_path):
    lab = new_lab(tmp_path / "lab")
    store, nav, first = launched(lab)
    assert first.seeds == [0] and [j.kind for j in first.jobs] == ["generate-data", "train", "evaluate"]
    with pytest.raises(LaunchError, match="seed 0 is not evaluated yet"):
        nav.launch_replicates("pil-control-b1")  # the crater rule still sees seed 0 first
    seed_evaluated(store, "pil-control-b1")
    out = nav.launch_replicates("pil-control-b1")
    train, *evaluates = out.jobs
    assert out.seeds == [1, 2] and [j.kind for j in out.jobs] == ["train", "evaluate", "evaluate"]
    assert train.spec["seeds"] == [1, 2] and "seed" not in train.spec and train.depends_on == [first.jobs[0].id]
    assert [(e.spec["seed"], e.spec["train_job"], e.depends_on) for e in evaluates] == \
        [(1, train.id, [train.id]), (2, train.id, [train.id])]
    assert all(j.spec["workspace_at_launch"]["hash"] for j in out.jobs)
    assert {j.id for j in out.jobs} <= {launch.job_id for launch in store.get("pil-control-b1").launches}
    with pytest.raises(LaunchError, match="evaluated or queued already"):
        nav.launch_replicates("pil-control-b1")
    # a diagnostic of seed 2 goes to the seeds' train job; one naming that job for seed 0 is refused
    diagnose = nav.diagnose("pil-control-b1", 2, "failure-modes", {})
    assert (diagnose.spec["train_job"], diagnose.spec["seed"], diagnose.depends_on) == (train.id, 2, [train.id])
    with pytest.raises(LaunchError, match=r"trained seeds \[1, 2\], not seed 0"):
        nav.diagnose("pil-control-b1", 0, "failure-modes", {}, train_job=train.id)
    # a failed multi-seed train job fails its seeds' evaluations, as any dependency does
    queue = JobQueue(lab)
    assert queue.claim("test", os.getpid()).id == first.jobs[0].id  # the dataset (not made here)
    queue.finish(first.jobs[0].id, "succeeded", result={"dataset_dir": str(tmp_path / "none")})
    for job in first.jobs[1:] + [diagnose]:  # out of the way (not run here)
        queue.cancel(job.id)
    assert queue.claim("test", os.getpid()).id == train.id
    queue.finish(train.id, "failed", error="boom")
    assert queue.claim("test", os.getpid()) is None
    assert [queue.get(e.id).state for e in evaluates] == ["failed", "failed"]
    store.append_note("pil-control-b1", {"kind": "debug", "text": "the seeds' job failed: fixed, relaunching"})
    assert nav.relaunch(train.id).state == "queued"  # relaunched, it trains both seeds again


def test_dagger_replicates_stay_one_train_job_per_seed(tmp_path):
    lab = new_lab(tmp_path / "lab")
    store, nav, _ = launched(lab, stream="dagger", card="dagger-b1")
    seed_evaluated(store, "dagger-b1")
    out = nav.launch_replicates("dagger-b1")
    assert [(j.kind, j.spec.get("seed")) for j in out.jobs] == [("train", 1), ("evaluate", 1), ("train", 2),
                                                               ("evaluate", 2)]
    assert all("seeds" not in j.spec for j in out.jobs)


def test_a_card_planned_all_at_once_launches_every_seed_in_one_train_job(tmp_path):
    lab = new_lab(tmp_path / "lab")
    store, nav, out = launched(lab, staged=False)
    assert out.seeds == [0, 1, 2]
    data, train, *evaluates = out.jobs
    assert data.kind == "generate-data" and train.spec["seeds"] == [0, 1, 2]
    assert [(e.kind, e.spec["seed"], e.depends_on) for e in evaluates] == [("evaluate", s, [train.id]) for s in
                                                                           (0, 1, 2)]
    assert {j.id for j in out.jobs} == {launch.job_id for launch in store.get("pil-control-b1").launches}


def _arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files if not k.startswith("__")}


def synthetic_dataset(out, n=600, seed=0):
    """A dataset directory load_dataset reads: BC rows (a smooth target plus label noise), no simulation."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0.0, 1.0, (n, 75)).astype(np.float32)
    action = np.stack([obs[:, 2], 0.5 * obs[:, 1], obs[:, 3] - 0.5], -1) + rng.normal(0, 0.2, (n, 3))
    out.mkdir(parents=True)
    np.savez(out / "chunk_00000.npz", obs=obs, action=action.astype(np.float32), t=np.arange(n),
             episode=np.zeros(n, np.int64), episode0=np.int64(0))
    chunk = out / "chunk_00000.npz"
    (out / "manifest.json").write_text(json.dumps({"format": FORMAT, "n_transitions": n, "chunks": [
        {"file": chunk.name, "n": n, "bytes": chunk.stat().st_size, "sha256": sha256_file(chunk)}]}))
    return out


def _multi_and_single_trained(tmp_path):
    """A launched card's replicates trained as one job and, for comparison, as one job per seed (in-process),
    shrunk for a test: a synthetic dataset, a 16 x 16 core and 60 updates (the envelope pins paper shapes)."""
    lab = new_lab(tmp_path / "lab")
    store, nav, first = launched(lab)
    queue = JobQueue(lab)
    data = first.jobs[0]
    assert queue.claim("test", os.getpid()).id == data.id
    queue.finish(data.id, "succeeded", result={"dataset_dir": str(synthetic_dataset(tmp_path / "data"))})
    for job in first.jobs[1:]:
        queue.cancel(job.id)
    config = nav.workspaces.config("pil-control-b1").model_dump(mode="json")
    config |= {"network": {**config["network"], "hidden": [16, 16]},
               "trainer": {"steps": 60, "batch_size": 32, "warmup_steps": 4, "steps_per_chunk": 10, "patience": 2}}
    base = {"card_id": "pil-control-b1", "config": config, "workspace": None, "data_job": data.id}
    # the one-seed jobs first, so they run first (the oldest runnable job is claimed)
    singles = {seed: queue.submit("train", {**base, "seed": seed}, depends_on=[data.id]) for seed in (1, 2)}
    seed_evaluated(store, "pil-control-b1")
    train, *evaluates = nav.launch_replicates("pil-control-b1").jobs
    for job in [train, *evaluates]:
        queue.merge_spec(job.id, {"config": config})
    for job in [*singles.values(), train]:
        assert run_in_process(lab, job.id) == 0, queue.get(job.id).error
    return lab, store, queue, queue.get(train.id), evaluates, {s: queue.get(j.id) for s, j in singles.items()}


@pytest.mark.slow
def test_one_train_job_of_two_seeds_writes_what_two_one_seed_jobs_write(tmp_path):
    lab, store, queue, train, evaluates, singles = _multi_and_single_trained(tmp_path)
    result = train.result
    assert result["seeds"] == [1, 2] and sorted(result["per_seed"]) == ["1", "2"]
    assert sorted((a.kind, Path(a.path).parent.name) for a in train.artefacts) == [("policy", "seed1"), ("policy", "seed2")]
    for seed, single in singles.items():
        mine, theirs = result["per_seed"][str(seed)], single.result
        assert mine["checkpoint"] == str(queue.runs / train.id / f"seed{seed}" / "policy.npz")
        assert verified_hash(mine["checkpoint"]) == mine["checkpoint_hash"]
        for key in ("steps", "best_step", "stop_reason"):
            assert mine[key] == theirs[key], key
        assert mine["best_val_loss"] == pytest.approx(theirs["best_val_loss"], rel=1e-4)
        a, b = _arrays(mine["checkpoint"]), _arrays(theirs["checkpoint"])
        assert sorted(a) == sorted(b)
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert result["per_seed"]["1"]["checkpoint_hash"] != result["per_seed"]["2"]["checkpoint_hash"]
    assert "seeds training" in train.progress.message  # e.g. "step 60/60 loss … (1/2 seeds training)"


@pytest.mark.slow
def test_the_seeds_of_one_train_job_are_evaluated_into_the_card_with_their_own_hashes(tmp_path):
    lab, store, queue, train, evaluates, _ = _multi_and_single_trained(tmp_path)
    for job in evaluates:
        queue.merge_spec(job.id, {"episodes": 1})
        assert run_in_process(lab, job.id) == 0, queue.get(job.id).error
    seeds = {s.seed: s for s in store.get("pil-control-b1").results.seeds}
    assert sorted(seeds) == [0, 1, 2]
    for job, seed in zip(evaluates, (1, 2), strict=True):
        assert seeds[seed].provenance.job_id == job.id
        assert seeds[seed].provenance.checkpoint_hash == train.result["per_seed"][str(seed)]["checkpoint_hash"]
    assert [p for p in binding_problems(queue, store, "pil-control-b1") if "job-x" not in p.detail] == []


def test_a_jailed_evaluation_reads_its_own_seeds_checkpoint_of_the_seeds_job(tmp_path):
    from navlab.lab import sandbox
    from navlab.lab.jobs.jailing import jail_plan

    if sandbox.jail_problem() is not None:
        pytest.skip(f"no sandbox here: {sandbox.jail_problem()}")
    lab = new_lab(tmp_path / "lab")
    workspace = tmp_path / "ws"
    (workspace / "plugins").mkdir(parents=True)
    (workspace / "plugins" / "head.py").write_text("X = 1\n")  # plugin code: the job is jailed
    queue = JobQueue(lab)
    train = queue.submit("train", {"seeds": [1, 2], "workspace": str(workspace)})
    assert queue.claim("test", os.getpid()).id == train.id
    paths = {s: queue.runs / train.id / f"seed{s}" / "policy.npz" for s in (1, 2)}
    for path in paths.values():
        path.parent.mkdir(parents=True)
        path.write_bytes(b"x")
    queue.finish(train.id, "succeeded", result={"seeds": [1, 2], "per_seed": {
        str(s): {"checkpoint": str(p), "checkpoint_hash": "0" * 64} for s, p in paths.items()}})
    evaluate = queue.submit("evaluate", {"seed": 2, "train_job": train.id, "workspace": str(workspace)},
                            depends_on=[train.id])
    plan = jail_plan(queue, lab, queue.get(evaluate.id))
    assert paths[2] in plan.readable and paths[1] not in plan.readable
    orphan = queue.submit("evaluate", {"seed": 0, "train_job": train.id, "workspace": str(workspace)},
                          depends_on=[train.id])
    assert "trained seeds [1, 2], not seed 0" in jail_plan(queue, lab, queue.get(orphan.id))

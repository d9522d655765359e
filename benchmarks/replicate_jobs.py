"""A card's two replicate seeds as two train jobs (one a seed, as before) vs ONE train job (``seeds: [1, 2]``,
one program: `navlab.sim.train.seeds.fit_seeds`), in the same run, through the lab's real job system.

    python benchmarks/replicate_jobs.py [--scale tiny|small] [--paradigm pil-control] [--transitions 2000]
                                        [--out benchmarks/results]

A fresh lab; one generate-data job makes the demonstrations both arms share (timed apart); then each arm
runs its train jobs in a `Worker` (each job its own process: Python and JAX start, dataset load, compile,
train, checkpoint), with its own empty JAX compilation cache, so the second one-seed job gets the first
one's compiled program from the cache as it would in a lab. Wall-clock per arm (worker start to the last
job's end) and per job (its recorded start to end; ``fit`` / ``fit_seeds``' own train loop beside it); each
seed's best held-out loss in both arms (the same training within float tolerance). The training is the
anchor's at ``--scale`` (steps, batch, network); only the dataset is cut to ``--transitions``.
Prints a table, writes JSON with the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import machine  # noqa: E402

SEEDS = [1, 2]


def _span(job) -> float:
    return datetime.fromisoformat(job.finished).timestamp() - datetime.fromisoformat(job.started).timestamp()


def _run_arm(lab: Path, specs: list[dict], data_job: str, cache: Path) -> dict:
    from navlab.lab.jobs import JobQueue
    from navlab.lab.jobs.worker import Worker

    queue = JobQueue(lab)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(cache)  # the job processes inherit it (runner keeps it)
    jobs = [queue.submit("train", spec, depends_on=[data_job]) for spec in specs]
    t0 = time.perf_counter()
    Worker(lab, poll_s=0.05).run(max_jobs=len(jobs))
    wall = time.perf_counter() - t0
    jobs = [queue.get(j.id) for j in jobs]
    failed = [f"{j.id}: {j.error}" for j in jobs if j.state != "succeeded"]
    if failed:
        raise SystemExit(f"train jobs failed: {failed}; see their logs under {lab / 'runs'}")
    per_seed = {}
    for job in jobs:
        entries = job.result["per_seed"] if "per_seed" in job.result else {str(job.spec["seed"]): job.result}
        per_seed |= {s: {"best_val_loss": e["best_val_loss"], "steps": e["steps"], "stop_reason": e["stop_reason"]}
                     for s, e in entries.items()}
    return {"wall_s": wall, "jobs": [{"id": j.id, "seeds": j.spec.get("seeds") or [j.spec["seed"]],
                                      "job_s": _span(j), "train_loop_s": j.result["wall_s"]} for j in jobs],
            "per_seed": per_seed}


def measure(paradigm: str, scale: str, transitions: int) -> dict:
    from navlab.lab.anchors import anchor_config
    from navlab.lab.jobs import JobQueue
    from navlab.lab.jobs.worker import Worker
    from tests.labs import new_lab

    exp = anchor_config(paradigm, scale)
    config = exp.model_dump(mode="json")
    with tempfile.TemporaryDirectory(prefix="nodrift-bench-replicates-") as tmp:
        lab = new_lab(Path(tmp) / "lab")
        queue = JobQueue(lab)
        data = queue.submit("generate-data", {**exp.dataset.model_dump(), "transitions": transitions,
                                              "body": exp.body, "dataset_dir": str(Path(tmp) / "data")})
        t0 = time.perf_counter()
        Worker(lab, poll_s=0.05).run(max_jobs=1)
        data_s = time.perf_counter() - t0
        if queue.get(data.id).state != "succeeded":
            raise SystemExit(f"generate-data failed: {queue.get(data.id).error}")
        base = {"config": config, "workspace": None, "data_job": data.id}
        two = _run_arm(lab, [{**base, "seed": s} for s in SEEDS], data.id, Path(tmp) / "cache-two")
        one = _run_arm(lab, [{**base, "seeds": SEEDS}], data.id, Path(tmp) / "cache-one")
    rel = {s: abs(one["per_seed"][s]["best_val_loss"] - two["per_seed"][s]["best_val_loss"])
           / abs(two["per_seed"][s]["best_val_loss"]) for s in two["per_seed"]}
    return {"paradigm": paradigm, "scale": scale, "transitions": transitions, "seeds": SEEDS,
            "trainer": config["trainer"], "network_hidden": config["network"]["hidden"], "generate_data_s": data_s,
            "two_jobs": two, "one_job": one, "speedup": two["wall_s"] / one["wall_s"],
            "best_val_loss_rel_diff": rel}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--paradigm", default="pil-control", help="an offline paradigm that trains seeds together")
    ap.add_argument("--scale", default="tiny", choices=["tiny", "small"])
    ap.add_argument("--transitions", type=int, default=2000, help="demonstrations (shared by both arms)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    r = measure(args.paradigm, args.scale, args.transitions)
    print(f"{args.paradigm} @{args.scale}: trainer {r['trainer']}, core {r['network_hidden']}, "
          f"{args.transitions} transitions (generate-data {r['generate_data_s']:.1f} s, not in the arms)")
    print(f"{'arm':<28} {'wall':>9} {'per job (job / train loop)':>40}")
    for name, arm in (("two jobs (seed 1, seed 2)", r["two_jobs"]), ("one job (seeds [1, 2])", r["one_job"])):
        jobs = ", ".join(f"{j['job_s']:.1f} / {j['train_loop_s']:.1f} s" for j in arm["jobs"])
        print(f"{name:<28} {arm['wall_s']:>7.1f} s {jobs:>40}")
    print(f"one job is {r['speedup']:.2f}x faster; best held-out loss per seed differs by "
          + ", ".join(f"seed {s}: {d:.1e}" for s, d in r["best_val_loss_rel_diff"].items()) + " (relative)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"replicate_jobs_{args.paradigm}_{args.scale}.json"
    path.write_text(json.dumps({**r, "machine": machine()}, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

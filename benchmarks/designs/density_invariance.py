"""The density-invariance auxiliary head (paper Hybrid II A/B) against its matched control, at small scale.

    python benchmarks/designs/density_invariance.py [--episodes 100] [--scale small] [--weight 0.002]
                                                    [--out benchmarks/results]

Builds both DAgger cards through MCP with the proof harness (tests/navlab/proofs/support.py): the design
(`network.auxiliary = [density-invariance, weight --weight]`, the shipped example plugin) and the control (the
anchor as it is); a real worker runs every job, the evaluation is the pinned six-density sweep with
`--episodes` per density. Writes JSON (machine, composites, per-density success, the aux loss per round,
job wall times). One seed (0): indicative only.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
# The jailed checks' process limit (64) counts every thread of the user on the machine: on a shared one
# (other JAX processes running) a check's own JAX threads then fail to start (SIGABRT). Raise it here.
os.environ.setdefault("NODRIFT_JAIL_PROCESSES", "1024")

# weight 0.002: 41.3 vs the control's 38.3; 0.02: 20.8 (small, seed 0, 100 episodes; results/density_invariance_*)
AUX = {"name": "density-invariance", "weight": 0.002, "params": {"thin": 0.25, "phantoms": 2}}


def machine() -> dict:
    import jax

    d = jax.devices()[0]
    return {"platform": d.platform, "device": getattr(d, "device_kind", str(d)), "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "python": platform.python_version(), "host": platform.node()}


def job_rows(lab: Path, outcome) -> list[dict]:
    from navlab.lab.jobs import JobQueue

    rows = []
    for ref in outcome.jobs:
        job = JobQueue(lab).get(ref["id"])
        wall = (datetime.fromisoformat(job.finished) - datetime.fromisoformat(job.started)).total_seconds()
        rows.append({"id": job.id, "kind": job.kind, "state": job.state, "wall_s": wall, "error": job.error,
                     **({"rounds": job.result.get("rounds")} if job.kind == "train" and job.result else {}),
                     **({"per_density": job.result.get("per_density")} if job.kind == "evaluate" and job.result
                        else {})})
    return rows


async def main(args) -> dict:
    from tests.navlab.proofs.support import Design, build_and_run, example

    parent = f"anchor:dagger@{args.scale}"
    cards = [Design("dagger-b1", "dagger", parent, "density-invariance auxiliary head",
                    plugins={"density_invariance_aux.py": example("density_invariance_aux.py")},
                    changes={"network.auxiliary": [{**AUX, "weight": args.weight}]}),
             Design("dagger-b2", "dagger", parent, "matched control (no auxiliary)")]
    lab = Path(tempfile.mkdtemp(prefix="density-invariance-")) / "lab"
    out = {"scale": args.scale, "episodes_per_density": args.episodes, "seed": 0,
           "auxiliary": {**AUX, "weight": args.weight}, "cards": {}}
    for design in cards:
        t = time.perf_counter()
        outcome = await build_and_run(lab, design, episodes=args.episodes, job_timeout_s=args.job_timeout_s)
        out["cards"][design.card_id] = {"title": design.title, "composite": outcome.composite,
                                        "wall_s": time.perf_counter() - t, "jobs": job_rows(lab, outcome)}
        print(design.card_id, design.title, "composite", outcome.composite, flush=True)
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--scale", default="small", choices=("small", "tiny"))
    p.add_argument("--weight", type=float, default=AUX["weight"])
    p.add_argument("--job-timeout-s", type=float, default=3600.0)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = p.parse_args()
    result = asyncio.run(main(args))
    result = {"machine": machine(), "load_avg_at_end": os.getloadavg(), **result,
              "note": "one seed: indicative only"}
    path = Path(args.out) / f"density_invariance_{args.scale}_w{args.weight:g}.json"
    path.write_text(json.dumps(result, indent=1, default=str))
    print(path)

"""The strafe-and-brake design at small scale: the design card and its matched control, built and run
through MCP by the roles (the proof harness, tests/navlab/proofs/support.py), full evaluation sweep.

    python benchmarks/designs/strafe_brake.py [--episodes 100] [--lab DIR] [--out benchmarks/results]

Writes benchmarks/results/design_strafe_brake.json: the machine, each card's seed-0 composite and
per-density success, its jobs' wall times and the demonstrations' lateral-velocity labels. One seed
each: the numbers are indicative only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import anyio  # noqa: E402
import numpy as np  # noqa: E402

from navlab.lab.jobs import JobQueue  # noqa: E402
from navlab.sim.datasets import load_dataset  # noqa: E402
from tests.navlab.proofs.support import Design, build_and_run, example  # noqa: E402

LAYER = [{"name": "strafe-brake", "params": {"within": 1.0}}]


def designs() -> list[Design]:
    return [Design("pil-control-b1", "pil-control", "anchor:pil-control@small", "strafe-and-brake expert layer",
                   plugins={"strafe_brake.py": example("strafe_brake.py")}, changes={"dataset.expert_layers": LAYER}),
            Design("pil-control-b2", "pil-control", "anchor:pil-control@small", "matched control (no layer)")]


async def run(lab: Path, episodes: int) -> dict:
    cards = {}
    for design in designs():
        start = time.perf_counter()
        out = await build_and_run(lab, design, episodes=episodes, job_timeout_s=3600.0)
        queue = JobQueue(lab)
        jobs = [queue.get(j["id"]) for j in out.jobs]
        data = next(j for j in jobs if j.kind == "generate-data")
        vy = load_dataset(data.result["dataset_dir"])["action"][:, 1] if data.result else np.zeros(0)
        [seed] = [s for s in out.card.results.seeds if s.seed == 0] if out.card.results else [None]
        cards[design.card_id] = {
            "title": design.title, "changes": design.changes, "composite": out.composite,
            "success_by_density": {str(d.density): d.success / d.episodes for d in seed.densities} if seed else None,
            "jobs": [{"kind": j.kind, "state": j.state, "error": j.error,
                      "wall_s": (j.result or {}).get("wall_s")} for j in jobs],
            "labels_vy": {"rows": int(vy.size), "nonzero_fraction": float(np.mean(vy != 0)) if vy.size else None,
                          "mean_abs": float(np.mean(np.abs(vy))) if vy.size else None},
            "wall_s": time.perf_counter() - start}
        print(design.card_id, out.composite, f"{cards[design.card_id]['wall_s']:.0f} s", flush=True)
    return cards


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=100, help="episodes per density of the evaluation sweep")
    p.add_argument("--lab", type=Path, default=None, help="lab directory (default: a fresh temporary one)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args()
    lab = args.lab or Path(tempfile.mkdtemp(prefix="strafe-brake-")) / "lab"
    cards = anyio.run(run, lab, args.episodes)
    import jax

    result = {"design": "strafe-brake", "scale": "small", "episodes_per_density": args.episodes, "seeds": [0],
              "note": "one seed per card: indicative only",
              "machine": {"platform": platform.platform(), "device": jax.devices()[0].platform,
                          "cpu_count": os.cpu_count(), "python": platform.python_version(),
                          "load_avg_at_end": os.getloadavg()},
              "cards": cards}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "design_strafe_brake.json"
    path.write_text(json.dumps(result, indent=1, default=str))
    print(f"-> {path}")


if __name__ == "__main__":
    main()

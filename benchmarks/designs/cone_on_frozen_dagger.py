"""The collision cone on a frozen DAgger checkpoint, and its control, at small scale through the harness.

    python benchmarks/designs/cone_on_frozen_dagger.py [--episodes 100] [--out benchmarks/results]

The control is a DAgger card from ``anchor:dagger@small`` trained and evaluated by the roles (MCP) and a
real worker; the design is an inference-time card freezing its seed 0 under the built-in
``collision-cone`` (default parameters), built and run the same way (tests/navlab/proofs/support.py).
Both are evaluated on the pinned sweep with ``--episodes`` per density (100 is the full evaluation).
Writes the two seed-0 composites, per-density success and the wall times as JSON. One seed: the
numbers are indicative only.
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


def summary(outcome, wall_s: float) -> dict:
    [seed] = [s for s in outcome.card.results.seeds if s.seed == 0]
    return {"card": outcome.card_id, "composite": outcome.composite, "wall_s": round(wall_s, 1),
            "jobs": outcome.jobs, "success_by_density": {str(d.density): d.success / d.episodes for d in seed.densities}}


async def run(episodes: int) -> dict:
    from tests.navlab.proofs.support import Design, build_and_run
    from tests.navlab.proofs.test_cone_on_frozen_dagger import cone_design

    control = Design("dagger-b1", "dagger", "anchor:dagger@small", "small DAgger: the checkpoint to freeze")
    with tempfile.TemporaryDirectory(prefix="nodrift-cone-") as tmp:
        lab = Path(tmp) / "lab"
        t = time.perf_counter()
        base = await build_and_run(lab, control, episodes=episodes, job_timeout_s=3600)
        t_control = time.perf_counter() - t
        t = time.perf_counter()
        cone = await build_and_run(lab, cone_design("small"), episodes=episodes, job_timeout_s=3600)
        t_design = time.perf_counter() - t
    return {"control": summary(base, t_control), "design": summary(cone, t_design),
            "delta_composite": (cone.composite - base.composite) if None not in (cone.composite, base.composite)
            else None}


def main() -> None:
    import anyio

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    result = anyio.run(run, args.episodes)
    record = {"benchmark": "cone_on_frozen_dagger", "scale": "small", "episodes_per_density": args.episodes,
              "seeds": [0], "note": "one seed: indicative only",
              "machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "load_avg": os.getloadavg()},
              **result}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"cone_on_frozen_dagger_{args.episodes}ep.json"
    path.write_text(json.dumps(record, indent=1, default=str))
    for role in ("control", "design"):
        sys.stderr.write(f"{role}: composite {record[role]['composite']} in {record[role]['wall_s']} s\n")
    sys.stderr.write(f"wrote {path}\n")


if __name__ == "__main__":
    main()

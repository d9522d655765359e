"""The lateral nudge head after the trajectory tracker at small scale: the design card and its matched
control (same Pure Pursuit lookahead, no head), built and run through MCP by the roles (the proof
harness, tests/navlab/proofs/support.py), full evaluation sweep.

    python benchmarks/designs/nudge_head.py [--episodes 100] [--scale small|tiny] [--lab DIR] [--out benchmarks/results]

Until the evaluate job loads plugin policies (navlab.lab.policy_export, another part of issue 14) the
design card's evaluate job fails; this script then runs the same sweep (`navlab.sim.evaluation.evaluate`,
same episodes) in this process with the card's plugins loaded (``--sweep-in-process`` does the same
for the control, to compare that path with the job's: 55.56 both at tiny scale, 1 episode). Writes benchmarks/results/design_nudge_head.json: the machine,
each card's seed-0 composite and per-density success, how it was evaluated, the jobs' wall times and
the policy's lateral velocity on the demonstrations. One seed each: the numbers are indicative only.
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

from navlab.lab import components, trainers  # noqa: E402
from navlab.lab.jobs import JobQueue  # noqa: E402
from navlab.lab.workspace import CONFIG, load_config_text  # noqa: E402
from navlab.sim.datasets import load_dataset  # noqa: E402
from tests.navlab.proofs.support import Design, build_and_run, example  # noqa: E402

SAME = {"controller.lookahead_index": 5}  # the tracker both cards share


def designs(scale: str = "small") -> list[Design]:
    return [Design("pil-trajectory-b1", "pil-trajectory", f"anchor:pil-trajectory@{scale}",
                   "matched control: Pure Pursuit at lookahead 5, no head", changes=dict(SAME)),
            Design("pil-trajectory-b2", "pil-trajectory", f"anchor:pil-trajectory@{scale}",
                   "lateral nudge head after the tracker", plugins={"lateral_nudge.py": example("lateral_nudge.py")},
                   changes={**SAME, "network.tracker_head": "lateral-nudge"})]


def seconds(started: str | None, finished: str | None) -> float | None:
    from datetime import datetime

    if not (started and finished):
        return None
    return (datetime.fromisoformat(finished) - datetime.fromisoformat(started)).total_seconds()


def in_process(lab: Path, design: Design, checkpoint: str, episodes: int, obs: np.ndarray, sweep: bool) -> dict:
    """The policy's vy on the demonstrations and (``sweep``) the pinned sweep of the trained policy, in this
    process with the card's plugins loaded."""
    from navlab.sim.evaluation import evaluate

    workspace = lab / "workspaces" / design.card_id
    components.load_plugins(workspace, design.card_id)
    exp = load_config_text((workspace / CONFIG).read_text(), design.card_id)
    policy, params, _ = trainers.load_policy(exp, checkpoint)
    vy = np.asarray(policy(params, obs))[:, 1]
    out = {"policy_vy_on_demonstrations": {"rows": int(vy.size), "nonzero_fraction": float(np.mean(vy != 0)),
                                           "mean_abs": float(np.mean(np.abs(vy)))}}
    if sweep:
        start = time.perf_counter()
        result = evaluate(policy, params, episodes=episodes, body=exp.body)
        out.update(composite=result.composite, eval_hash=result.eval_hash, wall_s=time.perf_counter() - start,
                   success_by_density=result.rates("success")["success"])
    return out


async def run(lab: Path, episodes: int, scale: str, sweep: bool) -> dict:
    cards = {}
    for design in designs(scale):
        start = time.perf_counter()
        out = await build_and_run(lab, design, episodes=episodes, job_timeout_s=3600.0)
        queue = JobQueue(lab)
        jobs = [queue.get(j["id"]) for j in out.jobs]
        data, train = (next(j for j in jobs if j.kind == k) for k in ("generate-data", "train"))
        obs = load_dataset(data.result["dataset_dir"])["obs"][:4096]
        seed = next((s for s in (out.card.results.seeds if out.card.results else []) if s.seed == 0), None)
        cards[design.card_id] = {
            "title": design.title, "changes": design.changes, "composite_recorded_in_card": out.composite,
            "success_by_density_recorded": {str(d.density): d.success / d.episodes for d in seed.densities}
            if seed else None,
            "jobs": [{"kind": j.kind, "state": j.state, "error": (j.error or "")[:300] or None,
                      "wall_s": seconds(j.started, j.finished)} for j in jobs],
            "in_process": in_process(lab, design, train.result["checkpoint"], episodes, obs, sweep or seed is None)
            if train.result else None,
            "wall_s": time.perf_counter() - start}
        print(design.card_id, out.composite, (cards[design.card_id]["in_process"] or {}).get("composite"),
              f"{cards[design.card_id]['wall_s']:.0f} s", flush=True)
    return cards


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=100, help="episodes per density of the evaluation sweep")
    p.add_argument("--scale", default="small", choices=("small", "tiny"), help="anchor scale (tiny: a smoke run)")
    p.add_argument("--sweep-in-process", action="store_true",
                   help="also sweep in-process the cards whose evaluate job recorded results (to compare the paths)")
    p.add_argument("--lab", type=Path, default=None, help="lab directory (default: a fresh temporary one)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args()
    lab = args.lab or Path(tempfile.mkdtemp(prefix="nudge-head-")) / "lab"
    load_start = os.getloadavg()
    cards = anyio.run(run, lab, args.episodes, args.scale, args.sweep_in_process)
    import jax

    result = {"design": "lateral nudge head after the trajectory tracker", "scale": args.scale,
              "episodes_per_density": args.episodes, "seeds": [0], "note": "one seed per card: indicative only",
              "machine": {"platform": platform.platform(), "device": jax.devices()[0].platform,
                          "cpu_count": os.cpu_count(), "python": platform.python_version(),
                          "load_avg_at_start": load_start, "load_avg_at_end": os.getloadavg()},
              "cards": cards}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "design_nudge_head.json"
    path.write_text(json.dumps(result, indent=1, sort_keys=True, default=float))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

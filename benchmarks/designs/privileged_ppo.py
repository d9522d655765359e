"""Run a privileged-PPO design and its matched control at small scale through the proof harness.

Shared by clearance_critic.py and set_encoder_aux.py: both cards start from `anchor:ppo-privileged@small`
(400k env steps, 64 envs unless `--total-steps` says less), are built through the MCP tools by the
roles, run by a real worker (jailed: the design has plugins) and evaluated on the full pinned sweep
(`--episodes` per density). Writes benchmarks/results/design_<name>.json with the machine, both
composites and their per-density success. One seed: indicative only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import anyio

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from benchmarks.navlab_ppo_throughput import machine  # noqa: E402
from tests.navlab.proofs.support import Design, build_and_run, example  # noqa: E402

PARENT = "anchor:ppo-privileged@small"


def summary(outcome, wall_s: float) -> dict:
    [seed] = [s for s in outcome.card.results.seeds if s.seed == 0]
    return {"card": outcome.card_id, "composite": outcome.composite, "wall_s": round(wall_s, 1),
            "jobs": [{k: j[k] for k in ("kind", "state", "error")} for j in outcome.jobs],
            "per_density": {str(d.density): {"episodes": d.episodes, "success": d.success, "collision": d.collision,
                                             "timeout": d.timeout} for d in seed.densities},
            "checkpoint_hash": seed.provenance.checkpoint_hash, "eval_config_hash": seed.provenance.eval_config_hash}


def main(name: str, title: str, plugin_file: str, changes: dict) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=100, help="episodes per density of the sweep (100)")
    ap.add_argument("--total-steps", type=int, default=None, help="env steps (default: the small anchor's 400k)")
    ap.add_argument("--control-json", type=Path, default=None,
                    help="reuse the matched control of another design's result (same anchor, steps, episodes)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    steps = {"trainer.total_steps": args.total_steps} if args.total_steps else {}
    design = Design("ppo-privileged-b1", "ppo-privileged", PARENT, title, plugins={plugin_file: example(plugin_file)},
                    changes={**changes, **steps})
    control = Design("ppo-privileged-b2", "ppo-privileged", PARENT, "matched control: privileged PPO",
                     changes=dict(steps))
    lab = Path(tempfile.mkdtemp(prefix=f"design-{name}-")) / "lab"
    results: dict = {"design": name, "parent": PARENT, "episodes_per_density": args.episodes,
                     "total_steps": args.total_steps or 400_000, "seed": 0, "machine": machine(),
                     "note": "one seed: indicative only"}

    async def run() -> None:
        t = time.perf_counter()
        results["design_card"] = summary(await build_and_run(lab, design, episodes=args.episodes,
                                                             job_timeout_s=7200.0), time.perf_counter() - t)
        if args.control_json:
            reused = json.loads(args.control_json.read_text())
            assert (reused["total_steps"], reused["episodes_per_density"]) == (results["total_steps"], args.episodes)
            results["control_card"] = {**reused["control_card"], "reused_from": str(args.control_json.name)}
            return
        t = time.perf_counter()
        results["control_card"] = summary(await build_and_run(lab, control, episodes=args.episodes,
                                                              job_timeout_s=7200.0), time.perf_counter() - t)

    anyio.run(run)
    results["load_avg_at_end"] = os.getloadavg()
    results["composites"] = {"design": results["design_card"]["composite"],
                             "control": results["control_card"]["composite"]}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"design_{name}.json"
    path.write_text(json.dumps(results, indent=1, default=str))
    print(f"{name}: design {results['composites']['design']} vs control {results['composites']['control']} -> {path}")
    return 0

"""Paper-scale training runs on one accelerator: wall-clock and the composite with its profile.

    python benchmarks/paper_scale.py pil-control [--transitions 8650000] [--steps 600000] [--out DIR]
    python benchmarks/paper_scale.py ppo --seconds 240 [--envs 512]

pil-control: expert data (8.65M transitions at δ 0.04) -> behaviour cloning (MLP 512-256-128, batch
512, 600k steps, the paper's optimiser) -> the pinned evaluation sweep. ppo: PPO on the kinematic
body for a wall-clock budget (the paper's 5e8 steps need more than one call allows; the record says
how many steps ran). Prints a table and writes JSON naming the machine and the device.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402


def machine() -> dict:
    d = jax.devices()[0]
    return {"platform": d.platform, "device": getattr(d, "device_kind", str(d)), "jax": jax.__version__,
            "python": platform.python_version(), "cpu_count": os.cpu_count()}


def evaluate_policy(policy_fn, params) -> dict:
    from navlab.evaluation import evaluate

    t = time.time()
    result = evaluate(policy_fn, params)
    return {"eval_s": time.time() - t, "composite": result.composite,
            "success": {str(d): r["success"] for d, r in result.per_density.items()}, "eval_hash": result.eval_hash}


def pil_control(args) -> dict:
    from navlab.datasets import generate_expert_dataset, load_dataset
    from navlab.train import bc
    from navlab.train.common import fit

    record = {"paradigm": "pil-control", "transitions": args.transitions, "steps": args.steps, "batch": 512}
    with tempfile.TemporaryDirectory(dir=args.scratch) as tmp:
        t = time.time()
        manifest = generate_expert_dataset(args.transitions, tmp, batch=args.gen_batch, chunk_size=1_000_000)
        record["datagen_s"] = time.time() - t
        record["expert_outcomes"] = manifest["expert_outcomes"]
        print(f"datagen {args.transitions} transitions in {record['datagen_s']:.1f} s", flush=True)
        data = load_dataset(tmp)
        data = {"obs": data["obs"], "action": data["action"]}
    cfg = bc.default_config()
    cfg = dataclasses.replace(cfg, warmup_steps=min(cfg.warmup_steps, args.steps // 10),
                              loop=dataclasses.replace(cfg.loop, total_steps=args.steps,
                                                       steps_per_chunk=min(10_000, args.steps)))
    trainer = bc.make_trainer(cfg, data)
    t = time.time()
    result = fit(trainer, jax.random.PRNGKey(0))
    record.update(train_s=time.time() - t, trained_steps=result.steps, stop_reason=result.stop_reason,
                  best_val_loss=result.best_val_loss,
                  samples_per_s=result.steps * cfg.batch_size / (time.time() - t))
    print(f"train {result.steps} steps in {record['train_s']:.1f} s ({result.stop_reason}); val {result.best_val_loss}",
          flush=True)
    record.update(evaluate_policy(bc.make_policy_fn(cfg.network), result.params))
    return record


def ppo(args) -> dict:
    from navlab.train import ppo as ppo_mod
    from navlab.train.common import fit

    cfg = ppo_mod.default_config()
    cfg = dataclasses.replace(cfg, num_envs=args.envs, total_steps=args.max_steps)
    trainer = ppo_mod.make_trainer(cfg)
    deadline = time.time() + args.seconds
    steps = {"n": 0}

    def progress(report) -> bool:
        steps["n"] = report.step * trainer.samples_per_step
        return time.time() > deadline

    t = time.time()
    result = fit(trainer, jax.random.PRNGKey(0), progress=progress)
    wall = time.time() - t
    record = {"paradigm": "ppo", "envs": args.envs, "wall_s": wall, "env_steps": result.steps * trainer.samples_per_step,
              "env_steps_per_s": result.steps * trainer.samples_per_step / wall, "stop_reason": result.stop_reason}
    print(f"ppo {record['env_steps']:.3g} env steps in {wall:.0f} s", flush=True)
    record.update(evaluate_policy(trainer.policy_fn, result.params))
    return record


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["pil-control", "ppo"])
    ap.add_argument("--transitions", type=int, default=8_650_000)
    ap.add_argument("--steps", type=int, default=600_000)
    ap.add_argument("--gen-batch", type=int, default=8192)
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=240)
    ap.add_argument("--max-steps", type=int, default=500_000_000)
    ap.add_argument("--scratch", default=None, help="folder for the temporary dataset")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    record = pil_control(args) if args.what == "pil-control" else ppo(args)
    record["machine"] = machine()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"paper_{args.what}_{record['machine']['platform']}.json"
    path.write_text(json.dumps(record, indent=1, default=str))
    print(json.dumps(record, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Paper-scale training runs on one accelerator: wall-clock and the composite with its profile.

    python benchmarks/paper_scale.py pil-control [--transitions 8650000] [--steps 600000] [--data DIR]
                                     [--action-noise 0.2,0,0.3] [--history 3] [--maf 0.3] [--tag NAME]
    python benchmarks/paper_scale.py iql [--steps 600000] [--data DIR]
    python benchmarks/paper_scale.py ppo --seconds 240 [--envs 512]

pil-control: expert data (8.65M transitions at δ 0.04; ``--action-noise`` perturbs the executed
command, labels stay the expert's) -> behaviour cloning (MLP 512-256-128, batch 512, 600k steps, the
paper's optimiser; ``--history`` previous commands read) -> the pinned evaluation sweep. iql: the
same data -> IQL (batch 256, 600k steps). ppo: PPO on the kinematic body for a wall-clock budget
(the paper's 5e8 steps need more than one call allows; the record says how many steps ran).
``--data DIR`` keeps the generated dataset there and reuses it on the next run with the same
generation options. Prints a table and writes JSON naming the machine and the device.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.machine import machine  # noqa: E402

import jax  # noqa: E402


EPISODES = 100  # per density: the pinned sweep (``--episodes`` lowers it for a smoke run only)
BODY = "kinematic"  # ``--body go1``: the same runs on the Go1 under its frozen locomotion policy


def evaluate_policy(policy_fn, params) -> dict:
    from navlab.sim.evaluation import evaluate

    t = time.time()
    result = evaluate(policy_fn, params, episodes=EPISODES, body=BODY)
    return {"eval_s": time.time() - t, "composite": result.composite,
            **result.rates("success", "collision", "timeout"), "episodes": EPISODES, "eval_hash": result.eval_hash}


def expert_data(args, record: dict, tmp: str) -> dict:
    """Generate (or reuse, under ``--data``) the expert dataset; note its cost and outcomes in record."""
    from navlab.sim.config import default_config, default_expert_config
    from navlab.sim.datasets import generate_expert_dataset, load_dataset, load_manifest

    noise = tuple(float(x) for x in args.action_noise.split(","))
    where = Path(args.data) / f"{BODY}_n{args.transitions}_maf{args.maf}_noise{'-'.join(map(str, noise))}" if args.data else Path(tmp)
    record.update(transitions=args.transitions, maf=args.maf, action_noise=list(noise), body=BODY)
    if (where / "manifest.json").exists():
        manifest = load_manifest(where)
        print(f"reusing {where}", flush=True)
    else:
        t = time.time()
        manifest = generate_expert_dataset(args.transitions, where, batch=args.gen_batch, chunk_size=1_000_000,
                                           expert_config=default_expert_config().replace(maf=args.maf),
                                           action_noise=noise, env_config=default_config().replace(body=BODY))
        record["datagen_s"] = time.time() - t
        print(f"datagen {args.transitions} transitions in {record['datagen_s']:.1f} s", flush=True)
    record["expert_outcomes"] = manifest["expert_outcomes"]
    return load_dataset(where)


def fit_and_evaluate(record: dict, trainer, batch: int, policy_fn) -> dict:
    from navlab.sim.train.common import fit

    t = time.time()
    result = fit(trainer, jax.random.PRNGKey(0))
    record.update(train_s=time.time() - t, trained_steps=result.steps, stop_reason=result.stop_reason,
                  best_val_loss=result.best_val_loss, samples_per_s=result.steps * batch / (time.time() - t))
    print(f"train {result.steps} steps in {record['train_s']:.1f} s ({result.stop_reason}); val {result.best_val_loss}",
          flush=True)
    record.update(evaluate_policy(policy_fn, result.params))
    return record


def with_steps(cfg, steps: int):
    return dataclasses.replace(cfg, warmup_steps=min(cfg.warmup_steps, steps // 10),
                               loop=dataclasses.replace(cfg.loop, total_steps=steps,
                                                        steps_per_chunk=min(10_000, steps)))


def pil_control(args) -> dict:
    from navlab.sim.train import bc

    record = {"paradigm": "pil-control", "steps": args.steps, "batch": 512, "history": args.history}
    with tempfile.TemporaryDirectory(dir=args.scratch) as tmp:
        data = expert_data(args, record, tmp)
        data = {"obs": data["obs"], "action": data["action"]}
    cfg = with_steps(bc.default_config(), args.steps)
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, history=args.history))
    return fit_and_evaluate(record, bc.make_trainer(cfg, data), cfg.batch_size, bc.make_policy_fn(cfg.network))


def iql(args) -> dict:
    from navlab.sim.train import iql as iql_mod

    record = {"paradigm": "iql", "steps": args.steps, "batch": 256}
    with tempfile.TemporaryDirectory(dir=args.scratch) as tmp:
        data = iql_mod.from_expert_dataset(expert_data(args, record, tmp))
    cfg = with_steps(iql_mod.default_config(), args.steps)
    return fit_and_evaluate(record, iql_mod.make_trainer(cfg, data), cfg.batch_size,
                            iql_mod.make_policy_fn(cfg.networks.actor))


def ppo(args) -> dict:
    from navlab.sim.train import ppo as ppo_mod
    from navlab.sim.train.common import fit

    cfg = ppo_mod.default_config()
    cfg = dataclasses.replace(cfg, num_envs=args.envs, total_steps=args.max_steps)
    from navlab.sim.config import default_config

    trainer = ppo_mod.make_trainer(cfg, env_config=default_config().replace(body=BODY))
    deadline = time.time() + args.seconds
    steps = {"n": 0}

    def progress(report) -> bool:
        steps["n"] = report.step * trainer.samples_per_step
        return time.time() > deadline

    t = time.time()
    result = fit(trainer, jax.random.PRNGKey(0), progress=progress)
    wall = time.time() - t
    record = {"paradigm": "ppo", "body": BODY, "envs": args.envs, "wall_s": wall, "env_steps": result.steps * trainer.samples_per_step,
              "env_steps_per_s": result.steps * trainer.samples_per_step / wall, "stop_reason": result.stop_reason}
    print(f"ppo {record['env_steps']:.3g} env steps in {wall:.0f} s", flush=True)
    record.update(evaluate_policy(trainer.policy_fn, result.params))
    return record


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["pil-control", "iql", "ppo"])
    ap.add_argument("--transitions", type=int, default=8_650_000)
    ap.add_argument("--steps", type=int, default=600_000)
    ap.add_argument("--gen-batch", type=int, default=8192)
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=240)
    ap.add_argument("--max-steps", type=int, default=500_000_000)
    ap.add_argument("--scratch", default=None, help="folder for the temporary dataset")
    ap.add_argument("--data", default=None, help="keep / reuse generated datasets in this folder")
    ap.add_argument("--action-noise", default="0,0,0", help="std of the executed command's noise: vx,vy,vyaw")
    ap.add_argument("--maf", type=float, default=0.3, help="the expert's minimum alignment factor")
    ap.add_argument("--history", type=int, default=3, help="previous commands the BC network reads (0-3)")
    ap.add_argument("--tag", default="", help="suffix of the result file name")
    ap.add_argument("--episodes", type=int, default=100, help="evaluation episodes per density (100 = pinned)")
    ap.add_argument("--body", default="kinematic", help="kinematic or go1")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    global EPISODES, BODY
    EPISODES, BODY = args.episodes, args.body
    record = {"pil-control": pil_control, "iql": iql, "ppo": ppo}[args.what](args)
    record["machine"] = machine()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"paper_{args.what}{'_' + args.tag if args.tag else ''}_{record['machine']['platform']}.json"
    path.write_text(json.dumps(record, indent=1, default=str))
    print(json.dumps(record, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Go1 body benchmarks: NavEnv throughput on the go1 body, and the privileged expert driving it.

    python3 benchmarks/go1_body.py throughput [--batches 16] [--steps 50] [--policy PATH | --untrained]
    python3 benchmarks/go1_body.py expert [--episodes 10] [--policy PATH]
    python3 benchmarks/go1_body.py all --gpu            # batches 4096 8192, 100 episodes per density

throughput: control steps/s of ``jax.vmap(NavEnv.step)`` with body go1 (frozen policy MLP + 5 MJX
substeps + analytic LiDAR + collision) under one ``lax.scan`` of ``--steps`` steps with random
in-range commands, best of ``--reps`` warm calls; the XLA compile time is measured apart (lower +
compile). expert: ``evaluate_expert(body="go1")`` over the six evaluation densities.

Writes benchmarks/results/go1_<name>[_gpu].json (or into --out) with the machine, the device, the
jax version and the policy file's record (``trained`` False when --untrained: a cost measurement,
not a locomotion result). Needs only numpy, jax, optax, mujoco, mujoco-mjx.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax.numpy as jnp
from navlab_bench import time_random_rollout, write as _write


def write(name: str, data: dict, out: Path, gpu: bool) -> None:
    _write(name, data, out, gpu, prefix="go1")


def policy_config(args):
    """(Go1Config, record) for --policy / --untrained / the shipped file."""
    from navlab.sim.bodies.go1 import Go1Config
    from navlab.sim.bodies import go1_weights as wlib

    path = args.policy
    if args.untrained:
        path = str(Path(tempfile.mkdtemp()) / wlib.POLICY_FILE)
        wlib.save_policy(path, wlib.untrained_policy())
    rec = wlib.load_policy(path).record
    return Go1Config(policy_path=path), rec


def bench_throughput(args, body_config) -> dict:
    from navlab import make_env
    from navlab.sim.config import default_config

    rows = []
    for dens in args.densities:
        env = make_env(default_config().replace(body="go1", density=dens), body_config=body_config)
        for b in args.batches:
            steps = args.steps
            s, rate, compile_s = time_random_rollout(env, b, steps, args.reps)
            row = {"density": dens, "batch": b, "steps": steps, "compile_s": round(compile_s, 2),
                   "control_steps_per_s": rate, "physics_steps_per_s": 5 * rate,
                   "finite_obs": bool(jnp.all(jnp.isfinite(s.obs))),
                   "fell_share": float(jnp.mean(s.outcome == 4))}
            rows.append(row)
            print(f"δ {dens:<5} batch {b:>6}: {row['control_steps_per_s']:>12,.0f} control-steps/s "
                  f"(compile {compile_s:.1f} s)", flush=True)
    return {"rows": rows}


def bench_expert(args, body_config) -> dict:
    from navlab.sim.config import EVAL_DENSITIES
    from navlab.sim.evaluation import evaluate_expert

    t = time.time()
    res = evaluate_expert(episodes=args.episodes, densities=EVAL_DENSITIES, body="go1", body_config=body_config)
    out = {str(d): {k: res.per_density[d][k] for k in ("success", "collision", "fall", "timeout")}
           for d in res.per_density}
    for d, r in out.items():
        print(f"δ {d:<5}: success {r['success']:.2f}  collision {r['collision']:.2f}  fall {r['fall']:.2f}  "
              f"timeout {r['timeout']:.2f}", flush=True)
    return {"episodes_per_density": args.episodes, "per_density": out, "wall_s": time.time() - t,
            "eval_hash": res.eval_hash}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("which", choices=["throughput", "expert", "all"])
    ap.add_argument("--gpu", action="store_true", help="GPU sizes: batches 4096 8192, 100 episodes")
    ap.add_argument("--batches", type=int, nargs="*", default=None)
    ap.add_argument("--densities", type=float, nargs="*", default=[0.04])
    ap.add_argument("--steps", type=int, default=None, help="control steps per timed call")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=None, help="expert episodes per density")
    ap.add_argument("--policy", default=None, help="policy .npz (default: the shipped one)")
    ap.add_argument("--untrained", action="store_true", help="a fresh untrained policy (cost only)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)
    args.batches = args.batches or ([4096, 8192] if args.gpu else [16])
    args.steps = args.steps or (200 if args.gpu else 20)
    args.episodes = args.episodes or (100 if args.gpu else 4)
    body_config, record = policy_config(args)
    out = Path(args.out)
    common = {"policy_record": {k: record.get(k) for k in ("trained", "steps", "device", "wall_clock_s",
                                                           "final_tracking", "seed")}}
    if args.which in ("throughput", "all"):
        write("throughput", {**common, **bench_throughput(args, body_config)}, out, args.gpu)
    if args.which in ("expert", "all"):
        write("expert", {**common, **bench_expert(args, body_config)}, out, args.gpu)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Brax's PPO trainer against our locomotion trainer on the Go1 joystick task, in one process, in turn
(issue 17, item 5b).

    python benchmarks/peers/brax_locomotion.py --scale small     # CPU: 128 envs, hidden (64, 64), 8 minibatches
    python benchmarks/peers/brax_locomotion.py --scale paper     # GPU: Playground's 8192 envs, (512, 256, 128), 5·10⁷ steps
    [--steps N] [--envs B] [--eval-envs E] [--arms ours,brax] [--tag NAME]

Both arms get one configuration, our ``LocoPPOConfig`` defaults (MuJoCo Playground's Go1 joystick PPO) at
the scale's size: step budget, num_envs, unroll 20, 4 epochs × the scale's minibatches (Brax: ``batch_size``
= num_envs / minibatches, so one unroll per env per update and minibatches of equal size), γ 0.97, λ 0.95,
lr 3e-4 constant, entropy 1e-2, clip 0.3, value coefficient 0.5, global-norm clip 1, reward scaling 1,
advantages normalised, running observation normalisation ON (actor and critic inputs), swish MLPs of the
scale's sizes for the actor (48 inputs) and the privileged critic (61 inputs), a Gaussian with a
state-independent log-std from std e^-1, seed 0. What still differs: benchmarks/peers/brax_go1.py's docstring.

Timing (``benchmarks.peers.common``): ours runs its budget in 10 ``train_chunk`` calls (init included in
the call), Brax in 4 epochs (``num_evals=5``, evaluations off); env-steps/s (rollouts AND updates) counts
the parts after the compiling ones (ours: the first; Brax: the first two, as its epoch program compiles
again on the second), compile_s is the rest of the call (train_s).

Quality, measured the same way for both arms by our code: ``navlab.sim.locomotion.report.evaluate_tracking``
(the report's rollout: ``--eval-envs`` envs × 500 noise-free steps of the deterministic policy, one command
each) -> mean |error| of vx, vy, vyaw after a 1 s warm-up and the share of envs that fell. Writes
``benchmarks/results/peers_brax_go1_<scale>[_tag]_<platform>.json`` with ``benchmarks.machine.machine()``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.peers.common import (finish_record, parse_arms, peer_parser, rates, timed_brax_train,  # noqa: E402
                                     write_result)

import jax  # noqa: E402

SCALES = {
    "small": {"envs": 128, "minibatches": 8, "steps": 1_024_000, "hidden": (64, 64), "eval_envs": 256},
    "paper": {"envs": 8192, "minibatches": 32, "steps": 50_000_000, "hidden": (512, 256, 128), "eval_envs": 1024},
}
PARTS_OURS = 10  # train_chunk calls; the first one compiles
PARTS_BRAX = 4  # training epochs (num_evals - 1); the first compiles, and the second compiles again (the same
#                 signature under JAX_LOG_COMPILES, retraced inside Brax's trainer; as brax_ppo.py saw on NavEnv)
EVAL_STEPS = 500


def shared_config(envs: int, minibatches: int, steps: int, hidden: tuple[int, ...]):
    """The one configuration both trainers get: ``default_loco_config()`` at this scale, and the budget in
    iterations, rounded up to a multiple of both arms' parts (equal parts). Returns (config, iterations)."""
    from navlab.sim.locomotion.train import default_loco_config

    cfg = default_loco_config().replace(num_envs=envs, num_minibatches=minibatches, policy_hidden=hidden,
                                        value_hidden=hidden)
    it, m = -(-steps // cfg.steps_per_iteration), math.lcm(PARTS_OURS, PARTS_BRAX)
    it = -(-it // m) * m
    return cfg.replace(iterations_per_chunk=it // PARTS_OURS).validate(), it


def tracking(policy, n_envs: int) -> dict:
    """Our report's measurement of a trained policy (a ``Go1Policy`` or an ``action_fn``)."""
    from navlab.sim.locomotion.report import evaluate_tracking

    t = time.time()
    r = evaluate_tracking(policy, n_envs=n_envs, n_steps=EVAL_STEPS, seed=1)
    o = r["overall"]
    return {"eval_s": time.time() - t, "tracking": o, "regions": r["regions"],
            "err_sum": o["err_vx"] + o["err_vy"] + o["err_vyaw"], "fall_rate": o["fall_rate"]}


def train_ours(cfg) -> tuple[dict, object]:
    from navlab.sim.locomotion.train import LocoTrainer

    t = time.time()
    trainer = LocoTrainer(cfg)
    ts = trainer.init(jax.random.PRNGKey(0))
    parts, last = [], {}
    for _ in range(PARTS_OURS):
        t1 = time.time()
        ts, metrics = trainer.train_chunk(ts)
        last = {k: float(v) for k, v in jax.device_get(metrics).items()}  # blocks until the chunk is done
        parts.append((cfg.iterations_per_chunk * cfg.steps_per_iteration, time.time() - t1))
    rec = rates(parts, time.time() - t, warm=1)
    rec["last_chunk"] = {k: last[k] for k in ("reward", "fall", "err/vx", "err/vy", "err/vyaw") if k in last}
    return rec, trainer.export(ts)


def train_brax(cfg, iterations: int) -> tuple[dict, object]:
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_train
    from flax import linen

    from benchmarks.peers.brax_go1 import CRITIC_KEY, OBS_KEY, BraxGo1Env, brax_action_fn
    from benchmarks.peers.common import install_jax_shims

    install_jax_shims()
    env = BraxGo1Env(cfg.env)
    network = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=cfg.policy_hidden,
                                value_hidden_layer_sizes=cfg.value_hidden, activation=linen.swish,
                                policy_obs_key=OBS_KEY, value_obs_key=CRITIC_KEY, distribution_type="normal",
                                noise_std_type="log", init_noise_std=math.exp(cfg.init_log_std))
    rec, make_policy, params = timed_brax_train(
        brax_train.train, warm=2,
        environment=env, num_timesteps=iterations * cfg.steps_per_iteration, num_envs=cfg.num_envs,
        episode_length=env.episode_length, wrap_env_fn=env.wrap_for_training,
        learning_rate=cfg.learning_rate, entropy_cost=cfg.entropy_coef, discounting=cfg.discount,
        unroll_length=cfg.unroll_length, batch_size=cfg.num_envs // cfg.num_minibatches,
        num_minibatches=cfg.num_minibatches, num_updates_per_batch=cfg.update_epochs, normalize_observations=True,
        reward_scaling=cfg.reward_scaling, clipping_epsilon=cfg.clip_eps, gae_lambda=cfg.gae_lambda,
        max_grad_norm=cfg.max_grad_norm, normalize_advantage=True, vf_loss_coefficient=cfg.value_coef,
        network_factory=network, seed=0, num_evals=PARTS_BRAX + 1)
    rec["autoreset"] = "our env's in place (benchmarks.peers.brax_go1.InPlaceAutoReset)"
    return rec, brax_action_fn(make_policy, params)


def main(argv=None) -> int:
    ap = peer_parser(__doc__, SCALES)
    ap.add_argument("--eval-envs", type=int, default=None, help="envs of the tracking rollout (one command each)")
    args, arms = parse_arms(ap, argv)
    scale = SCALES[args.scale]
    cfg, iterations = shared_config(args.envs or scale["envs"], scale["minibatches"], args.steps or scale["steps"],
                                    scale["hidden"])
    eval_envs = args.eval_envs or scale["eval_envs"]
    steps = iterations * cfg.steps_per_iteration
    shared = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "env"}
    record = {"benchmark": "peers_brax_go1", "scale": args.scale, "shared": shared, "env_steps": steps,
              "eval": {"envs": eval_envs, "steps": EVAL_STEPS, "seed": 1}, "uptime_before": os.getloadavg(),
              "arms": {}}
    for arm in arms:
        print(f"== {arm}: {steps} env steps, {cfg.num_envs} envs, hidden {cfg.policy_hidden}", flush=True)
        load_before = os.getloadavg()
        rec, policy = train_ours(cfg) if arm == "ours" else train_brax(cfg, iterations)
        rec["load_avg_before_after"] = [load_before, os.getloadavg()]  # (1, 5, 15 min): other work skews rates
        print(f"   {rec['env_steps_per_s']:.0f} env-steps/s incl. updates, compile {rec['compile_s']:.1f} s, "
              f"train {rec['train_s']:.1f} s", flush=True)
        rec.update(tracking(policy, eval_envs))
        o = rec["tracking"]
        print(f"   |err| vx {o['err_vx']:.3f} vy {o['err_vy']:.3f} vyaw {o['err_vyaw']:.3f}, fell "
              f"{o['fall_rate']:.3f} ({rec['eval_s']:.0f} s to evaluate)", flush=True)
        record["arms"][arm] = rec
    a = finish_record(record)["arms"]
    if "throughput_ratio_ours_over_brax" in record:
        record["err_sum_ours_minus_brax"] = a["ours"]["err_sum"] - a["brax"]["err_sum"]
        record["fall_rate_ours_minus_brax"] = a["ours"]["fall_rate"] - a["brax"]["fall_rate"]
        record["goal_met"] = bool(record["throughput_ratio_ours_over_brax"] >= 1.5
                                  and record["err_sum_ours_minus_brax"] <= 0 and record["fall_rate_ours_minus_brax"] <= 0)
    print(f"\n| arm | env-steps/s incl. updates | compile s | train s | |err| vx / vy / vyaw | fall rate "
          f"({eval_envs} envs × {EVAL_STEPS} steps) |")
    print("|---|---|---|---|---|---|")
    for arm, r in a.items():
        o = r["tracking"]
        print(f"| {arm} | {r['env_steps_per_s']:.0f} | {r['compile_s']:.1f} | {r['train_s']:.1f} | "
              f"{o['err_vx']:.3f} / {o['err_vy']:.3f} / {o['err_vyaw']:.3f} | {o['fall_rate']:.3f} |")
    if "throughput_ratio_ours_over_brax" in record:
        print(f"ours / brax throughput {record['throughput_ratio_ours_over_brax']:.2f}×, Σ|err| "
              f"{record['err_sum_ours_minus_brax']:+.3f}, fall rate {record['fall_rate_ours_minus_brax']:+.3f}; "
              f"goal (≥ 1.5× at ≤ errors and falls) met: {record['goal_met']}")
    write_result(record, args.out, "peers_brax_go1", args.scale, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())

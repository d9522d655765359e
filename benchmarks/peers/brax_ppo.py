"""Brax's PPO trainer against ours on NavEnv, in one process, in turn (issue 17, item 5a).

    python benchmarks/peers/brax_ppo.py --scale small            # CPU: hidden (64, 64), 128 envs, 2.4 M steps
    python benchmarks/peers/brax_ppo.py --scale paper            # GPU: hidden (512, 256, 128), 512 envs, 1e8 steps
    [--steps N] [--envs B] [--episodes E] [--arms ours,brax] [--stock-autoreset] [--update lite] [--tag NAME]

Both arms get one configuration: step budget, num_envs, unroll 25, 8 epochs × 4 minibatches (Brax:
``num_updates_per_batch`` 8, ``batch_size`` = num_envs / 4, so one unroll per env per update and
minibatches of equal size), lr 3e-4, γ 0.997, λ 0.97, entropy 0.003, clip 0.15, value coefficient 0.5,
global-norm clip 0.5, reward scaling 0.01, advantages normalised, swish MLPs of the scale's sizes for the
policy and the value, Gaussian with a state-independent log-std starting at std 1, no observation
normaliser (ours is the identity), seed 0. What still differs: benchmarks/peers/brax_nav.py's docstring.

Timing: each trainer runs its budget in equal parts (ours: 10 chunks of ``fit``; Brax: 3 epochs, its
``num_evals=4`` with evaluations off). env-steps/s (rollouts AND updates) counts the parts after the
warm-up ones (ours: the first; Brax: the first two, as its epoch program compiles again on the second), compile_s is the
whole call's wall (train_s, set-up included) beyond its steps at that rate. Each trained policy then runs the pinned evaluation sweep
(``navlab.sim.evaluation.evaluate``, ``--episodes`` per density) -> composite. Writes
``benchmarks/results/peers_brax_ppo_<scale>[_tag]_<platform>.json`` with ``benchmarks.machine.machine()``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.peers.common import (finish_record, parse_arms, peer_parser, rates, timed_brax_train,  # noqa: E402
                                     write_result)

import jax  # noqa: E402

SCALES = {
    "small": {"envs": 128, "steps": 2_400_000, "hidden": (64, 64), "episodes": 20},
    "paper": {"envs": 512, "steps": 100_000_000, "hidden": (512, 256, 128), "episodes": 100},
}
PARTS_OURS = 10  # fit chunks; the first one compiles
PARTS_BRAX = 3  # training epochs (num_evals - 1); the first compiles, and with FreshAutoReset the second
#                 compiles again (seen with JAX_LOG_COMPILES; not with Brax's stock wrapper)


def shared_config(envs: int, steps: int, hidden: tuple[int, ...]):
    """The one configuration both trainers get: our PPO's defaults (``ppo.default_config()``, the paper's
    appendix B) at this scale. Iterations are rounded up to a multiple of both arms' parts (equal parts)."""
    from navlab.sim.nets import NetworkSpec
    from navlab.sim.train import ppo

    cfg = dataclasses.replace(ppo.default_config(), num_envs=envs,
                              policy=NetworkSpec(hidden=hidden, activation="swish", head="gaussian"),
                              value=NetworkSpec(hidden=hidden, activation="swish", head="scalar"))
    it, m = -(-steps // cfg.steps_per_iteration), PARTS_OURS * PARTS_BRAX
    it = -(-it // m) * m
    if cfg.warmup_steps or cfg.min_lr_ratio != 1.0 or cfg.clip_value or not cfg.normalize_advantages:
        raise ValueError("ppo.default_config() changed (schedule, value clipping or advantage normalisation): "
                         "map the change onto Brax's arguments in train_brax before comparing")
    return dataclasses.replace(cfg, total_steps=it * cfg.steps_per_iteration, updates_per_chunk=it // PARTS_OURS,
                               checkpoint_every_chunks=10**6)


def evaluate_policy(policy_fn, params, episodes: int) -> dict:
    from navlab.sim.evaluation import evaluate

    t = time.time()
    r = evaluate(policy_fn, params, episodes=episodes)
    return {"eval_s": time.time() - t, "composite": r.composite, "episodes": episodes, "eval_hash": r.eval_hash,
            **r.rates("success", "collision")}


def train_ours(cfg) -> tuple[dict, object, object]:
    from navlab.sim.train import ppo
    from navlab.sim.train.common import fit

    trainer = ppo.make_trainer(cfg)
    marks: list[tuple[int, float]] = []  # (iterations done, elapsed s) after each chunk

    def progress(report) -> bool:
        marks.append((report.step, report.elapsed_s))
        return False

    t = time.time()
    result = fit(trainer, jax.random.PRNGKey(0), progress=progress)
    total = time.time() - t
    parts, prev = [], (0, 0.0)
    for it, el in marks:
        parts.append(((it - prev[0]) * trainer.samples_per_step, el - prev[1]))
        prev = (it, el)
    rec = rates(parts, total, warm=1)
    return rec, trainer.policy_fn, result.params


def brax_network_factory(cfg):
    """Brax's ``make_ppo_networks`` at our configuration's sizes: swish MLPs, a Gaussian with a
    state-independent log-std from std 1 (call it with (obs size, action size))."""
    from brax.training.agents.ppo import networks as ppo_networks
    from flax import linen

    return functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=cfg.policy.hidden,
                             value_hidden_layer_sizes=cfg.value.hidden, activation=linen.swish,
                             distribution_type="normal", noise_std_type="log", init_noise_std=1.0)


def train_brax(cfg, stock_autoreset: bool) -> tuple[dict, object, object]:
    from brax.training.agents.ppo import train as brax_train

    from benchmarks.peers.brax_nav import BraxNavEnv, brax_policy_fn
    from benchmarks.peers.common import install_jax_shims

    install_jax_shims()
    env = BraxNavEnv()
    network = brax_network_factory(cfg)
    rec, make_policy, params = timed_brax_train(
        brax_train.train, warm=2,
        environment=env, num_timesteps=cfg.total_steps, num_envs=cfg.num_envs, episode_length=env.episode_length,
        wrap_env_fn=functools.partial(env.wrap_for_training, stock_autoreset=stock_autoreset,
                                      refresh_every=cfg.unroll_length),
        learning_rate=cfg.learning_rate, entropy_cost=cfg.entropy_coef, discounting=cfg.discount,
        unroll_length=cfg.unroll_length, batch_size=cfg.num_envs // cfg.num_minibatches,
        num_minibatches=cfg.num_minibatches, num_updates_per_batch=cfg.update_epochs, normalize_observations=False,
        reward_scaling=cfg.reward_scaling, clipping_epsilon=cfg.clip_eps, gae_lambda=cfg.gae_lambda,
        max_grad_norm=cfg.grad_clip, normalize_advantage=cfg.normalize_advantages,
        vf_loss_coefficient=cfg.value_coef, network_factory=network, seed=0, num_evals=PARTS_BRAX + 1)
    rec["autoreset"] = "brax stock (first episode)" if stock_autoreset else "fresh episode (benchmarks.peers)"
    return rec, brax_policy_fn(make_policy), params


def main(argv=None) -> int:
    ap = peer_parser(__doc__, SCALES)
    ap.add_argument("--episodes", type=int, default=None, help="evaluation episodes per density (100 = pinned)")
    ap.add_argument("--stock-autoreset", action="store_true", help="Brax's own AutoResetWrapper (replays one "
                    "forest per env; a throughput bound)")
    ap.add_argument("--update", choices=["full", "lite"], default="full", help="lite: 1 epoch × 1 minibatch per "
                    "rollout in both arms, so full − lite is 31/32 of the update's time and lite ≈ the rollout's")
    args, arms = parse_arms(ap, argv)
    scale = SCALES[args.scale]
    cfg = shared_config(args.envs or scale["envs"], args.steps or scale["steps"], scale["hidden"])
    if args.update == "lite":
        cfg = dataclasses.replace(cfg, update_epochs=1, num_minibatches=1)
    episodes = args.episodes or scale["episodes"]
    record = {"benchmark": "peers_brax_ppo", "scale": args.scale, "shared": {k: v for k, v in dataclasses.asdict(cfg).items() if not isinstance(v, tuple) or v},
              "env_steps": cfg.total_steps, "episodes_per_density": episodes, "uptime_before": os.getloadavg(),
              "arms": {}}
    for arm in arms:
        print(f"== {arm}: {cfg.total_steps} env steps, {cfg.num_envs} envs, hidden {cfg.policy.hidden}", flush=True)
        rec, policy_fn, params = (train_ours(cfg) if arm == "ours" else train_brax(cfg, args.stock_autoreset))
        print(f"   {rec['env_steps_per_s']:.0f} env-steps/s incl. updates, compile {rec['compile_s']:.1f} s, "
              f"train {rec['train_s']:.1f} s", flush=True)
        rec.update(evaluate_policy(policy_fn, params, episodes))
        print(f"   composite {rec['composite']:.1f} ({rec['eval_s']:.0f} s to evaluate)", flush=True)
        record["arms"][arm] = rec
    a = finish_record(record)["arms"]
    if "throughput_ratio_ours_over_brax" in record:
        record["composite_ours_minus_brax"] = a["ours"]["composite"] - a["brax"]["composite"]
        record["goal_met"] = bool(record["throughput_ratio_ours_over_brax"] >= 1.5
                                  and record["composite_ours_minus_brax"] >= 0)
    print(f"\n| arm | env-steps/s incl. updates | compile s | train s | composite ({episodes} ep/density) |")
    print("|---|---|---|---|---|")
    for arm, r in a.items():
        print(f"| {arm} | {r['env_steps_per_s']:.0f} | {r['compile_s']:.1f} | {r['train_s']:.1f} | {r['composite']:.1f} |")
    if "throughput_ratio_ours_over_brax" in record:
        print(f"ours / brax throughput {record['throughput_ratio_ours_over_brax']:.2f}×, composite "
              f"{record['composite_ours_minus_brax']:+.1f}; goal (≥ 1.5× at ≥ composite) met: {record['goal_met']}")
    write_result(record, args.out, "peers_brax_ppo", args.scale, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())

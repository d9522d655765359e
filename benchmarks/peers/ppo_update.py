"""The PPO update alone, ours against Brax's, on one rollout of the same size (issue 17, item 5a's gap).

    python benchmarks/peers/ppo_update.py [--scale small|paper] [--repeats 40 (0: FLOPs only)] [--arms ours,brax] [--tag NAME]

brax_ppo.py times whole iterations (rollout + update); this times the update only, each arm jitted on
its own: ours is ``ppo.make_learner(cfg).update`` (GAE once, then 8 epochs × 4 minibatches over the
rollout's transitions, shuffled per epoch); Brax's is built from its own pieces exactly as its
``ppo.train`` composes them (``compute_ppo_loss``, ``gradients.loss_and_pgrad``, clip-by-global-norm +
Adam; 8 epochs × 4 minibatches over env segments of the unroll, GAE per minibatch). Inputs are random
rollouts of one shape (``--scale``: brax_ppo.py's envs and network sizes, unroll 25), so only the update's
own cost differs. Also timed: each arm's per-epoch shuffle alone — ours permutes T·B transitions, Brax
permutes B segments — since on the CPU a permutation is a sort. Median of ``--repeats`` warm calls.
Writes ``benchmarks/results/peers_ppo_update_<scale>[_tag]_<platform>.json``.
"""

from __future__ import annotations

import functools
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.peers.brax_ppo import SCALES, brax_network_factory, shared_config  # noqa: E402
from benchmarks.peers.common import install_jax_shims, parse_arms, peer_parser, write_result  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402


def median_ms(fn, *args, repeats: int) -> float | None:
    """Median wall of ``repeats`` warm calls (None with ``repeats`` 0: FLOPs only)."""
    if not repeats:
        return None
    jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return 1e3 * sorted(times)[len(times) // 2]


def update_flops(fn, *args) -> dict:
    """The update's FLOPs counted from its jaxpr (train_flops.py's counter: scan bodies × their length)."""
    from benchmarks.train_flops import jaxpr_flops

    f = jaxpr_flops(jax.make_jaxpr(fn)(*args).jaxpr)
    return {"update_matmul_gflop": f["matmul"] / 1e9, "update_other_gflop": f["other"] / 1e9}


def ours(cfg, key, repeats: int) -> dict:
    from navlab.sim.train import ppo

    learner = ppo.make_learner(cfg)
    T, B = cfg.unroll_length, cfg.num_envs
    k = jax.random.split(key, 6)
    obs = jax.random.uniform(k[0], (T, B, 75))
    rollout = ppo.Rollout(obs=obs, critic_obs=obs, action=jax.random.normal(k[1], (T, B, 3)),
                          log_prob=jax.random.normal(k[2], (T, B)), value=jax.random.normal(k[3], (T, B)),
                          reward=jax.random.normal(k[4], (T, B)),
                          done=(jax.random.uniform(k[5], (T, B)) < 0.01).astype(jnp.float32))
    state = learner.init(key)
    n, epochs = T * B, cfg.update_epochs
    shuffle = jax.jit(lambda key: jax.vmap(lambda kk: jax.random.permutation(kk, n))(jax.random.split(key, epochs)))
    args = (state, rollout, jnp.zeros((B,)), key)
    return {"update_ms": median_ms(jax.jit(learner.update), *args, repeats=repeats),
            **update_flops(learner.update, *args),
            "shuffle_ms": median_ms(shuffle, key, repeats=repeats), "shuffled_rows": n}


def brax(cfg, key, repeats: int) -> dict:
    install_jax_shims()
    import optax
    from brax.training import gradients, types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import losses as ppo_losses

    T, B, epochs, mbs = cfg.unroll_length, cfg.num_envs, cfg.update_epochs, cfg.num_minibatches
    net = brax_network_factory(cfg)(75, 3)
    params = ppo_losses.PPONetworkParams(policy=net.policy_network.init(key), value=net.value_network.init(key))
    norm = running_statistics.init_state(specs.Array((75,), jnp.float32))
    optimizer = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.learning_rate))
    loss_fn = functools.partial(ppo_losses.compute_ppo_loss, ppo_network=net, entropy_cost=cfg.entropy_coef,
                                discounting=cfg.discount, reward_scaling=cfg.reward_scaling, gae_lambda=cfg.gae_lambda,
                                clipping_epsilon=cfg.clip_eps, normalize_advantage=cfg.normalize_advantages,
                                vf_coefficient=cfg.value_coef)
    grad_fn = gradients.loss_and_pgrad(loss_fn, pmap_axis_name=None, has_aux=True)
    k = jax.random.split(key, 7)
    obs = jax.random.uniform(k[0], (B, T, 75))
    data = types.Transition(
        observation=obs, action=jax.random.normal(k[1], (B, T, 3)), reward=jax.random.normal(k[2], (B, T)),
        discount=jnp.ones((B, T)), next_observation=jax.random.uniform(k[3], (B, T, 75)),
        extras={"state_extras": {"truncation": jnp.zeros((B, T))},
                "policy_extras": {"raw_action": jax.random.normal(k[4], (B, T, 3)),
                                  "log_prob": jax.random.normal(k[5], (B, T)),
                                  "distribution_params": net.policy_network.apply(norm, params.policy, obs)}})

    def minibatch_step(carry, mb):  # brax/training/agents/ppo/train.py: minibatch_step
        opt_state, p, key = carry
        key, key_loss = jax.random.split(key)
        (_, metrics), grads = grad_fn(p, norm, mb, key_loss)
        updates, opt_state = optimizer.update(grads, opt_state)
        return (opt_state, optax.apply_updates(p, updates), key), metrics

    def segments(key, x):  # its convert_data: one permutation of the B env segments per leaf
        return jax.random.permutation(key, x).reshape((mbs, -1) + x.shape[1:])

    def sgd_step(carry, _):  # its sgd_step
        opt_state, p, key = carry
        key, key_perm, key_grad = jax.random.split(key, 3)
        shuffled = jax.tree_util.tree_map(functools.partial(segments, key_perm), data)
        (opt_state, p, _), metrics = jax.lax.scan(minibatch_step, (opt_state, p, key_grad), shuffled, length=mbs)
        return (opt_state, p, key), metrics

    update = jax.jit(lambda o, p, key: jax.lax.scan(sgd_step, (o, p, key), (), length=epochs))
    leaves = len(jax.tree_util.tree_leaves(data))
    shuffle = jax.jit(lambda key: jax.vmap(lambda kk: jax.tree_util.tree_map(functools.partial(segments, kk), data))(
        jax.random.split(key, epochs)))
    args = (optimizer.init(params), params, key)
    return {"update_ms": median_ms(update, *args, repeats=repeats), **update_flops(update, *args),
            "shuffle_ms": median_ms(shuffle, key, repeats=repeats), "shuffled_rows": B, "shuffled_leaves": leaves}


def main(argv=None) -> int:
    ap = peer_parser(__doc__, SCALES)
    ap.add_argument("--repeats", type=int, default=40, help="warm calls timed (0: count FLOPs only, no timing)")
    args, arms = parse_arms(ap, argv)
    if 0 < args.repeats < 3 or args.repeats < 0:
        ap.error("--repeats must be ≥ 3 (the median of warm calls), or 0 to count FLOPs only")
    scale = SCALES[args.scale]
    cfg = shared_config(args.envs or scale["envs"], args.steps or scale["steps"], scale["hidden"])
    key = jax.random.PRNGKey(0)
    from benchmarks.machine import machine

    record = {"benchmark": "peers_ppo_update", "scale": args.scale, "num_envs": cfg.num_envs,
              "unroll": cfg.unroll_length, "hidden": list(cfg.policy.hidden), "epochs": cfg.update_epochs,
              "minibatches": cfg.num_minibatches, "repeats": args.repeats, "uptime_before": os.getloadavg(),
              "arms": {arm: (ours if arm == "ours" else brax)(cfg, key, args.repeats) for arm in arms}}
    record["uptime_after"], record["machine"] = os.getloadavg(), machine()
    a = record["arms"]
    print(f"\n{cfg.num_envs} envs × {cfg.unroll_length} steps, hidden {cfg.policy.hidden}, "
          f"{cfg.update_epochs} epochs × {cfg.num_minibatches} minibatches, median of {args.repeats}")
    print("| arm | update ms | its per-epoch shuffles alone, ms (all epochs) | rows shuffled per epoch | "
          "update GFLOP (matmul + other) |")
    print("|---|---|---|---|---|")
    ms = lambda v: "—" if v is None else f"{v:.2f}"  # noqa: E731
    for arm, r in a.items():
        print(f"| {arm} | {ms(r['update_ms'])} | {ms(r['shuffle_ms'])} | {r['shuffled_rows']} | "
              f"{r['update_matmul_gflop']:.1f} + {r['update_other_gflop']:.1f} |")
    if len(a) == 2:
        record["flop_ratio_brax_over_ours"] = ((a["brax"]["update_matmul_gflop"] + a["brax"]["update_other_gflop"])
                                               / (a["ours"]["update_matmul_gflop"] + a["ours"]["update_other_gflop"]))
        print(f"brax / ours update FLOPs {record['flop_ratio_brax_over_ours']:.2f}×")
    if len(a) == 2 and args.repeats:
        record["update_ratio_ours_over_brax"] = a["ours"]["update_ms"] / a["brax"]["update_ms"]
        print(f"ours / brax update time {record['update_ratio_ours_over_brax']:.2f}×")
    write_result(record, args.out, "peers_ppo_update", args.scale, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())

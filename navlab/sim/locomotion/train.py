"""PPO for the Go1 joystick task: the frozen locomotion policy of the ``go1`` body.

    python3 -m navlab.sim.locomotion.train --steps 100000000 --envs 8192 --out DIR --time-limit-s 420

Depends only on numpy, jax, optax, mujoco, mujoco-mjx (runs on a bare GPU machine).

:func:`make_trainer` returns ``init(key) -> LocoTrainState`` and a jitted ``train_chunk(state) ->
(state, metrics)`` that scans ``iterations_per_chunk`` PPO iterations, each

    rollout:   lax.scan over ``unroll_length`` steps of the policy + vmapped ``JoystickEnv.step`` on
               ``num_envs`` envs (auto-reset); truncations are bootstrapped with the critic's value
               of the terminal critic observation (r + γ V(s_T)), falls are terminal;
    normalise: running mean / std of the actor and critic observations updated with the rollout;
    update:    :func:`navlab.sim.losses.gae`, then ``update_epochs`` × ``num_minibatches`` clipped-PPO steps
               with :func:`navlab.sim.losses.ppo_loss` (Adam, global-norm clip).

Networks (:mod:`navlab.sim.nets` building blocks): actor MLP (512, 256, 128) swish → tanh mean [12] and
state-independent log-std; critic MLP (512, 256, 128) swish on the 61-D privileged observation.
Defaults: MuJoCo Playground's Go1 joystick PPO (8192 envs, unroll 20, 32 minibatches, 4 epochs,
γ 0.97, λ 0.95, lr 3e-4, entropy 1e-2, clip 0.3, max grad norm 1, 200M steps).

The host loop :func:`train` reports progress (steps, reward, tracking errors, fall rate, steps/s,
ETA) to a callback, writes the policy file (:mod:`navlab.sim.bodies.go1_weights`) every
``save_every`` chunks and at the end, and stops before ``time_limit_s`` would be exceeded, so a run
cut short still leaves a usable, honestly recorded policy.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from navlab.sim.bodies import go1_physics as ph
from navlab.sim.bodies import go1_weights as wlib
from navlab.sim.locomotion.joystick import JoystickConfig, JoystickEnv, JoystickState, default_joystick_config
from navlab.sim.locomotion.options import train_parser
from navlab.sim.losses import gae, ppo_loss
from navlab.sim.nets import gaussian_entropy, gaussian_log_prob, mlp_apply, mlp_init, normalize
from navlab.sim.struct import pytree_dataclass
from navlab.sim.train.common import minibatch_epochs
from navlab.sim.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class LocoPPOConfig:
    num_envs: int = 8192
    unroll_length: int = 20
    num_minibatches: int = 32
    update_epochs: int = 4
    discount: float = 0.97
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4
    entropy_coef: float = 1e-2
    value_coef: float = 0.5
    clip_eps: float = 0.3
    max_grad_norm: float = 1.0
    reward_scaling: float = 1.0
    policy_hidden: tuple[int, ...] = (512, 256, 128)
    value_hidden: tuple[int, ...] = (512, 256, 128)
    init_log_std: float = -1.0  # ours: std 0.37; at 0.6 only 4% of random-policy steps had a reward > 0
    iterations_per_chunk: int = 10
    env: JoystickConfig = default_joystick_config()

    def replace(self, **kw: Any) -> "LocoPPOConfig":
        return dataclasses.replace(self, **kw)

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.unroll_length

    def validate(self) -> "LocoPPOConfig":
        n = self.num_envs * self.unroll_length
        if self.num_envs < 1 or self.unroll_length < 1 or self.iterations_per_chunk < 1:
            raise ConfigError(f"num_envs {self.num_envs}, unroll_length {self.unroll_length} and "
                             f"iterations_per_chunk {self.iterations_per_chunk} must be positive")
        if n % self.num_minibatches:
            raise ConfigError(f"num_envs × unroll_length = {n} must be divisible by num_minibatches "
                             f"{self.num_minibatches}")
        return self


def default_loco_config() -> LocoPPOConfig:
    return LocoPPOConfig()


# --------------------------------------------------------------------------- running normaliser


def rms_init(dim: int) -> dict:
    return {"count": jnp.asarray(1e-4, jnp.float32), "mean": jnp.zeros(dim, jnp.float32),
            "var": jnp.ones(dim, jnp.float32)}


def rms_update(rms: dict, x: jax.Array) -> dict:
    """Merge the batch x [N, d] into running mean / variance (parallel Welford)."""
    x = x.reshape(-1, x.shape[-1])
    n = jnp.asarray(x.shape[0], jnp.float32)
    bm, bv = jnp.mean(x, 0), jnp.var(x, 0)
    tot = rms["count"] + n
    delta = bm - rms["mean"]
    mean = rms["mean"] + delta * n / tot
    m2 = rms["var"] * rms["count"] + bv * n + delta ** 2 * rms["count"] * n / tot
    return {"count": tot, "mean": mean, "var": m2 / tot}


def rms_stats(rms: dict, min_std: float = 1e-2) -> dict:
    """{"mean", "std"} as :func:`navlab.sim.nets.normalize` reads them."""
    return {"mean": rms["mean"], "std": jnp.maximum(jnp.sqrt(rms["var"]), min_std)}


# --------------------------------------------------------------------------- networks


def actor_mean(policy: dict, obs_n: jax.Array) -> jax.Array:
    """Deterministic action [..., 12] = tanh(MLP(normalised obs))."""
    return jnp.tanh(mlp_apply(policy["mlp"], obs_n, jax.nn.swish))


def critic_value(value: dict, cobs_n: jax.Array) -> jax.Array:
    return mlp_apply(value["mlp"], cobs_n, jax.nn.swish)[..., 0]


@pytree_dataclass
class LocoTrainState:
    """params {"policy": {"mlp", "log_std"}, "value": {"mlp"}}; opt_state; norm {"actor", "critic"}
    running stats; env: batched JoystickState [B]; key; iteration [] i32."""

    params: Any
    opt_state: Any
    norm: Any
    env: JoystickState
    key: jax.Array
    iteration: jax.Array


class LocoTrainer:
    """``init(key)``, jitted ``train_chunk(state)``; see the module docstring."""

    def __init__(self, config: LocoPPOConfig | None = None):
        self.config = (config or default_loco_config()).validate()
        c = self.config
        self.env = JoystickEnv(c.env)
        self.optimizer = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.learning_rate))
        self.train_chunk = jax.jit(self._train_chunk)

    def init(self, key: jax.Array) -> LocoTrainState:
        c = self.config
        k_pi, k_v, k_env, key = jax.random.split(key, 4)
        policy = {"mlp": mlp_init(k_pi, ph.OBS_DIM, c.policy_hidden, ph.ACTION_DIM, final_scale=0.01),
                  "log_std": jnp.full(ph.ACTION_DIM, c.init_log_std, jnp.float32)}
        value = {"mlp": mlp_init(k_v, self.env.critic_observation_size, c.value_hidden, 1)}
        params = {"policy": policy, "value": value}
        env_state = jax.jit(jax.vmap(self.env.reset))(jax.random.split(k_env, c.num_envs))
        norm = {"actor": rms_init(ph.OBS_DIM), "critic": rms_init(self.env.critic_observation_size)}
        return LocoTrainState(params=params, opt_state=self.optimizer.init(params), norm=norm,
                              env=env_state, key=key, iteration=jnp.zeros((), jnp.int32))

    # ---- one iteration ------------------------------------------------------------------------
    def _iteration(self, ts: LocoTrainState, _):
        c = self.config
        a_stats, c_stats = rms_stats(ts.norm["actor"]), rms_stats(ts.norm["critic"])
        params = ts.params
        step_env = jax.vmap(self.env.step)

        # 1. rollout
        def rollout_step(carry, _):
            env_state, key = carry
            key, k_act = jax.random.split(key)
            obs, cobs = env_state.obs, env_state.critic_obs
            mean = actor_mean(params["policy"], normalize(a_stats, obs))
            log_std = params["policy"]["log_std"]
            raw = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
            logp = gaussian_log_prob(mean, log_std, raw)
            v = critic_value(params["value"], normalize(c_stats, cobs))
            nxt = step_env(env_state, jnp.clip(raw, -1.0, 1.0))
            v_final = critic_value(params["value"], normalize(c_stats, nxt.final_critic_obs))
            reward = nxt.reward * c.reward_scaling + c.discount * nxt.truncated * v_final
            out = {"obs": obs, "critic_obs": cobs, "action": raw, "log_prob": logp, "value": v,
                   "reward": reward, "done": nxt.done.astype(jnp.float32), "metrics": nxt.metrics,
                   "raw_reward": nxt.reward}
            return (nxt, key), out

        key, k_roll, k_upd = jax.random.split(ts.key, 3)
        (env_state, _), roll = jax.lax.scan(rollout_step, (ts.env, k_roll), None, length=c.unroll_length)
        last_value = critic_value(params["value"], normalize(c_stats, env_state.critic_obs))

        # 2. advantages (navlab.sim.losses.gae), then the normaliser update
        adv, target = gae(roll["reward"], roll["value"], roll["done"], last_value, c.discount, c.gae_lambda)
        norm = {"actor": rms_update(ts.norm["actor"], roll["obs"]),
                "critic": rms_update(ts.norm["critic"], roll["critic_obs"])}
        a_stats, c_stats = rms_stats(norm["actor"]), rms_stats(norm["critic"])

        # 3. epochs of minibatch clipped-PPO steps
        n = c.num_envs * c.unroll_length
        flat = {"obs": roll["obs"], "critic_obs": roll["critic_obs"], "action": roll["action"],
                "log_prob": roll["log_prob"], "value": roll["value"], "advantage": adv, "target": target}
        flat = {k: v.reshape(n, *v.shape[2:]) for k, v in flat.items()}

        def loss_fn(p, mb):
            mean = actor_mean(p["policy"], normalize(a_stats, mb["obs"]))
            log_std = p["policy"]["log_std"]
            logp = gaussian_log_prob(mean, log_std, mb["action"])
            v = critic_value(p["value"], normalize(c_stats, mb["critic_obs"]))
            ent = jnp.broadcast_to(gaussian_entropy(log_std), logp.shape)
            return ppo_loss(logp, mb["log_prob"], mb["advantage"], v, mb["value"], mb["target"], ent,
                            clip_eps=c.clip_eps, value_coef=c.value_coef, entropy_coef=c.entropy_coef,
                            normalize_advantages=True, clip_value=False)

        params, opt_state, lm = minibatch_epochs(loss_fn, self.optimizer, params, ts.opt_state, flat,
                                                 epochs=c.update_epochs, num_minibatches=c.num_minibatches,
                                                 key=k_upd)
        metrics = {k: jnp.mean(v) for k, v in roll["metrics"].items()}
        metrics.update({k: jnp.mean(v) for k, v in lm.items()})
        metrics["reward"] = jnp.mean(roll["raw_reward"])
        metrics["episode_end_rate"] = jnp.mean(roll["done"])
        new = ts.replace(params=params, opt_state=opt_state, norm=norm, env=env_state, key=key,
                         iteration=ts.iteration + 1)
        return new, metrics

    def _train_chunk(self, ts: LocoTrainState):
        ts, metrics = jax.lax.scan(self._iteration, ts, None, length=self.config.iterations_per_chunk)
        return ts, jax.tree_util.tree_map(jnp.mean, metrics)

    def export(self, ts: LocoTrainState) -> wlib.Go1Policy:
        """The deterministic actor + its observation normaliser as a :class:`Go1Policy` (no record)."""
        pol = jax.device_get(ts.params["policy"])
        stats = jax.device_get(rms_stats(ts.norm["actor"]))
        return wlib.Go1Policy(layers=[{"w": np.asarray(l["w"]), "b": np.asarray(l["b"])} for l in pol["mlp"]],
                              obs_mean=np.asarray(stats["mean"]), obs_std=np.asarray(stats["std"]), record={})


# --------------------------------------------------------------------------- host loop


def _device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')}"


def _stderr_progress(p: dict) -> None:
    print(f"[train-locomotion] steps {p['steps']:,} / {p['total_steps']:,}  reward {p['reward']:.4f}  "
          f"|err| vx {p['err_vx']:.3f} vy {p['err_vy']:.3f} vyaw {p['err_vyaw']:.3f}  "
          f"fall/step {p['fall_rate']:.5f}  {p['steps_per_s']:,.0f} steps/s  ETA {p['eta_s']:.0f} s",
          file=sys.stderr, flush=True)


def train(*, steps: int, out: str | Path, envs: int | None = None, seed: int = 0,
          time_limit_s: float | None = None, save_every: int = 5, config: LocoPPOConfig | None = None,
          progress: Callable[[dict], None] | None = _stderr_progress, eval_envs: int = 256,
          eval_steps: int = 500) -> dict:
    """Train for about ``steps`` env steps (whole chunks; stopped early by ``time_limit_s``), write
    ``out/go1_policy.npz`` (every ``save_every`` chunks and at the end) and return its record."""
    t_start = time.time()
    config = config or default_loco_config()
    if envs is not None:
        config = config.replace(num_envs=int(envs))
    config.validate()
    if steps <= 0:
        raise ValueError(f"steps {steps!r} must be positive (Playground: 2e8)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / wlib.POLICY_FILE
    trainer = LocoTrainer(config)
    ts = trainer.init(jax.random.PRNGKey(seed))
    per_chunk = config.steps_per_iteration * config.iterations_per_chunk
    n_chunks = max(1, math.ceil(steps / per_chunk))
    t0 = time.time()
    compiled = trainer.train_chunk.lower(ts).compile()
    compile_s = time.time() - t0
    print(f"[train-locomotion] compiled one chunk ({per_chunk:,} steps) in {compile_s:.1f} s on "
          f"{_device_name()}", file=sys.stderr, flush=True)
    history: list[dict] = []
    done_steps, chunk_times = 0, []
    last: dict = {}

    def write(final: bool) -> dict:
        record = {
            "trained": True, "final": final, "steps": done_steps, "steps_requested": int(steps),
            "stopped_early": final and done_steps < n_chunks * per_chunk,
            "wall_clock_s": round(time.time() - t_start, 1), "compile_s": round(compile_s, 1),
            "device": _device_name(), "jax_version": jax.__version__, "seed": int(seed),
            "config": dataclasses.asdict(config), "train_metrics": last, "history": history[-50:],
        }
        if final:
            from navlab.sim.locomotion.report import evaluate_tracking

            pol = trainer.export(ts)
            ev = evaluate_tracking(pol, n_envs=eval_envs, n_steps=eval_steps, seed=seed + 1)
            record["final_tracking"] = ev["overall"]
        pol = trainer.export(ts)
        wlib.save_policy(path, pol.replace(record=record))
        return record

    record: dict = {}
    for chunk in range(n_chunks):
        t1 = time.time()
        ts, metrics = compiled(ts)
        metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
        dt = time.time() - t1
        chunk_times.append(dt)
        done_steps += per_chunk
        last = metrics
        rate = per_chunk / dt
        eta = (n_chunks - chunk - 1) * float(np.mean(chunk_times[-5:]))
        p = {"steps": done_steps, "total_steps": n_chunks * per_chunk, "reward": metrics["reward"],
             "err_vx": metrics["err/vx"], "err_vy": metrics["err/vy"], "err_vyaw": metrics["err/vyaw"],
             "fall_rate": metrics["fall"], "steps_per_s": rate, "eta_s": eta,
             "elapsed_s": time.time() - t_start}
        history.append({k: (round(v, 6) if isinstance(v, float) else v) for k, v in p.items()})
        if not all(math.isfinite(v) for v in metrics.values()):
            print("[train-locomotion] non-finite metrics; stopping, keeping the last saved policy",
                  file=sys.stderr, flush=True)
            break
        if progress is not None:
            progress(p)
        is_last = chunk == n_chunks - 1
        out_of_time = (time_limit_s is not None
                       and time.time() - t_start + 1.5 * float(np.mean(chunk_times[-5:])) + 60.0 > time_limit_s)
        if is_last or out_of_time:
            record = write(final=True)
            if out_of_time and not is_last:
                print(f"[train-locomotion] time limit {time_limit_s} s: stopped after {done_steps:,} steps",
                      file=sys.stderr, flush=True)
            break
        if (chunk + 1) % save_every == 0:
            write(final=False)
    return record


def run(a: argparse.Namespace) -> int:
    """Train with the options of :func:`navlab.sim.locomotion.options.add_train_arguments`."""
    cfg = default_loco_config().replace(iterations_per_chunk=a.iterations_per_chunk, unroll_length=a.unroll,
                                        num_minibatches=a.minibatches, update_epochs=a.epochs)
    rec = train(steps=int(a.steps), out=a.out, envs=a.envs, seed=a.seed, time_limit_s=a.time_limit_s,
                save_every=a.save_every, config=cfg, eval_envs=a.eval_envs, eval_steps=a.eval_steps)
    print(f"[train-locomotion] wrote {Path(a.out) / wlib.POLICY_FILE}: {rec.get('steps', 0):,} steps, "
          f"tracking {rec.get('final_tracking')}", file=sys.stderr, flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(train_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())

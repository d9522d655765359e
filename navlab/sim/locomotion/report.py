"""Tracking report of a Go1 locomotion policy: per command region, mean |error| of vx, vy, vyaw and
the fall rate, as a markdown table and a PNG plot.

    python3 -m navlab.sim.locomotion.report --policy PATH --out DIR --envs 1024 --steps 500

Each env holds one command for ``steps`` control steps (noise-free observations, no resampling);
errors are |v − c| in the heading frame (``physics.body_velocity``), averaged over steps after a
``warmup`` (default 50 steps = 1 s) while the robot has not fallen; the fall rate is the share of
envs that fell at least once. Commands: a 10% standing (zero) share, a 10% pure-yaw share, the
rest uniform over the ranges. Regions (first match): standing (all zero), turning in place
(vx, vy = 0), lateral (|vy| ≥ 0.3), turning (|vyaw| ≥ 0.6), forward fast (vx ≥ 0.75), forward slow.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.locomotion.joystick import JoystickEnv, default_joystick_config, sample_command
from navlab.sim.locomotion.options import report_parser
from navlab.sim.bodies.go1_weights import Go1Policy, load_policy, policy_action

REGIONS = ("standing", "turn_in_place", "lateral", "turning", "forward_fast", "forward_slow")


def region_of(cmd: np.ndarray) -> np.ndarray:
    """Region index [N] of commands [N, 3] (order of :data:`REGIONS`, first match)."""
    vx, vy, w = cmd[:, 0], cmd[:, 1], cmd[:, 2]
    conds = [np.all(cmd == 0, axis=1), (vx == 0) & (vy == 0), np.abs(vy) >= 0.3, np.abs(w) >= 0.6,
             vx >= 0.75, np.ones(len(cmd), bool)]
    return np.select(conds, np.arange(len(REGIONS)))


def evaluate_tracking(policy: Go1Policy | Callable[[jax.Array], jax.Array], *, n_envs: int = 1024,
                      n_steps: int = 500, seed: int = 0, warmup: int = 50) -> dict:
    """Roll the frozen policy out; return {"overall": {...}, "regions": {name: {...}}} with
    err_vx / err_vy / err_vyaw (m/s, rad/s), fall_rate and n_envs per region. ``policy``: a
    :class:`Go1Policy`, or any deterministic ``action_fn(obs [B, 48]) -> action [B, 12]`` (jax-traceable;
    e.g. another trainer's policy, measured the same way)."""
    if n_envs < 1 or n_steps <= warmup:
        raise ValueError(f"n_envs {n_envs} must be ≥ 1 and n_steps {n_steps} > warmup {warmup}")
    cfg = default_joystick_config().replace(noise_level=0.0, resample_steps=10 ** 9, episode_steps=10 ** 9)
    env = JoystickEnv(cfg)
    if isinstance(policy, Go1Policy):
        action_fn = functools.partial(policy_action, policy.as_jax())
    else:
        action_fn = policy
    key = jax.random.PRNGKey(seed)
    k_cmd, k_env = jax.random.split(key)
    cmds = jax.vmap(lambda k: sample_command(k, cfg))(jax.random.split(k_cmd, n_envs))

    @jax.jit
    def run(k_env, cmds):
        s = jax.vmap(env.reset)(jax.random.split(k_env, n_envs))
        s = s.replace(command=cmds, obs=s.obs.at[:, 45:48].set(cmds))

        def body(carry, t):
            s, alive, sums, count = carry
            a = action_fn(s.obs)
            nxt = jax.vmap(env.step)(s, a)
            fell = nxt.metrics["fall"] > 0
            err = jnp.stack([nxt.metrics["err/vx"], nxt.metrics["err/vy"], nxt.metrics["err/vyaw"]], -1)
            use = (alive & ~fell & (t >= warmup))[:, None]
            return (nxt, alive & ~fell, sums + jnp.where(use, err, 0.0), count + use[:, 0]), None

        init = (s, jnp.ones(n_envs, bool), jnp.zeros((n_envs, 3)), jnp.zeros(n_envs))
        (s, alive, sums, count), _ = jax.lax.scan(body, init, jnp.arange(n_steps))
        return alive, sums, count

    alive, sums, count = jax.device_get(run(k_env, cmds))
    cmds = np.asarray(cmds)
    reg = region_of(cmds)

    def summary(mask) -> dict:
        n = int(mask.sum())
        c = count[mask].sum()
        e = sums[mask].sum(0) / max(c, 1.0)
        return {"n_envs": n, "err_vx": float(e[0]), "err_vy": float(e[1]), "err_vyaw": float(e[2]),
                "fall_rate": float(1.0 - alive[mask].mean()) if n else float("nan")}

    return {"overall": summary(np.ones(n_envs, bool)),
            "regions": {name: summary(reg == i) for i, name in enumerate(REGIONS)},
            "n_steps": n_steps, "warmup": warmup, "seed": seed}


def markdown_table(result: dict, record: dict | None = None) -> str:
    lines = ["| region | envs | mean abs err vx (m/s) | vy (m/s) | vyaw (rad/s) | fall rate |",
             "|---|---|---|---|---|---|"]
    rows = [*result["regions"].items(), ("overall", result["overall"])]
    for name, r in rows:
        lines.append(f"| {name} | {r['n_envs']} | {r['err_vx']:.3f} | {r['err_vy']:.3f} | "
                     f"{r['err_vyaw']:.3f} | {r['fall_rate']:.3f} |")
    head = ["# Go1 locomotion tracking report", "",
            f"{result['overall']['n_envs']} envs × {result['n_steps']} control steps (50 Hz), warm-up "
            f"{result['warmup']} steps, seed {result['seed']}."]
    if record is not None:
        head.append(f"Policy record: trained={record.get('trained')}, steps={record.get('steps')}, "
                    f"device={record.get('device')}, wall_clock_s={record.get('wall_clock_s')}.")
    return "\n".join(head + [""] + lines) + "\n"


def plot(result: dict, path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["regions"])
    x = np.arange(len(names))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for i, (k, lab) in enumerate((("err_vx", "vx"), ("err_vy", "vy"), ("err_vyaw", "vyaw"))):
        ax1.bar(x + (i - 1) * 0.27, [result["regions"][n][k] for n in names], 0.27, label=lab)
    ax1.set_xticks(x, names, rotation=30, ha="right")
    ax1.set_ylabel("mean |error| (m/s, rad/s)")
    ax1.legend()
    ax1.set_title("tracking error by command region")
    ax2.bar(x, [result["regions"][n]["fall_rate"] for n in names], color="tab:red")
    ax2.set_xticks(x, names, rotation=30, ha="right")
    ax2.set_ylabel("fall rate")
    ax2.set_ylim(0, 1)
    ax2.set_title("falls")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(policy_path: str | Path | None, out: str | Path, *, n_envs: int = 1024,
                 n_steps: int = 500, seed: int = 0) -> dict:
    """Evaluate the policy file and write tracking.md, tracking.png, tracking.json under ``out``."""
    policy = load_policy(policy_path)
    res = evaluate_tracking(policy, n_envs=n_envs, n_steps=n_steps, seed=seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tracking.md").write_text(markdown_table(res, policy.record))
    plot(res, out / "tracking.png")
    (out / "tracking.json").write_text(json.dumps({"result": res, "record": policy.record,
                                                   "device": str(jax.devices()[0])}, indent=1, default=str))
    return res


def run(a: argparse.Namespace) -> int:
    """Write the report with the options of :func:`navlab.sim.locomotion.options.add_report_arguments`."""
    res = write_report(a.policy, a.out, n_envs=a.envs, n_steps=a.steps, seed=a.seed)
    print(markdown_table(res), file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(report_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())

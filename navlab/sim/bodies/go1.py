"""``go1``: the Unitree Go1 in MJX under a frozen learned locomotion policy.

One ``step`` (50 Hz): build the 48-D proprioception from the MJX state and the command
(``navlab.sim.bodies.go1_physics``), run the frozen actor (``navlab.sim.bodies.go1_weights``) to 12 joint
targets, then 5 × 0.004 s physics steps of PD control (Kp 35, Kd 0.5) on the feet-only model
(``go1_model``). Obstacles and LiDAR stay analytic in ``NavEnv`` from ``pose()``.

- ``pose`` = trunk (x, y, yaw); ``velocity`` = heading-frame (vx, vy, vyaw).
- ``fallen`` = trunk height < ``min_height`` (0.15 m) or tilt > ``max_tilt_deg`` (60°) or any
  non-finite qpos / qvel, latched. A non-finite physics result is never kept: the step keeps the
  previous MJX state and records the fall, and ``pose`` / ``velocity`` read the last finite values,
  so the evaluation never sees NaN.
- Commands: ``NavEnv`` clips them to the envelope's ranges before ``step`` (so under jit an
  out-of-range command is clipped); :meth:`Go1Body.check_command` is the eager check that raises
  :class:`~navlab.sim.errors.CommandRangeError` naming the range, used by :meth:`Go1Body.step_checked`.
- The policy file: ``Go1Config.policy_path`` (default: the shipped
  ``navlab/sim/bodies/go1_policy/go1_policy.npz``); missing / corrupt / wrong-shaped files raise
  :class:`~navlab.sim.errors.Go1PolicyError` when the body is built.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.errors import CommandRangeError
from navlab.sim.struct import pytree_dataclass


@dataclasses.dataclass(frozen=True)
class Go1Config:
    """policy_path None = the shipped policy; fall limits (documented in ``go1_physics``);
    command ranges the eager check enforces (the envelope's)."""

    policy_path: str | None = None
    min_height: float = 0.15
    max_tilt_deg: float = 60.0
    vx_range: tuple[float, float] = (0.0, 1.5)
    vy_range: tuple[float, float] = (-0.6, 0.6)
    vyaw_range: tuple[float, float] = (-1.2, 1.2)

    def replace(self, **kw: Any) -> "Go1Config":
        return dataclasses.replace(self, **kw)


@pytree_dataclass
class Go1State:
    """data: mjx.Data; last_action [12]; fallen [] bool (latched); pose [3] and vel [3]: the last
    finite trunk (x, y, yaw) and heading-frame velocity."""

    data: Any
    last_action: jax.Array
    fallen: jax.Array
    pose: jax.Array
    vel: jax.Array


class Go1Body:
    name = "go1"

    def __init__(self, config: Go1Config | None = None, dt: float = 0.02):
        from navlab.sim.bodies import go1_model as gm
        from navlab.sim.bodies import go1_physics as ph
        from navlab.sim.bodies.go1_weights import load_policy

        self.config = config or Go1Config()
        if abs(dt - ph.CTRL_DT) > 1e-9:
            raise ValueError(f"the go1 body runs at ctrl_dt {ph.CTRL_DT} s (5 × 0.004 s physics); got dt {dt}")
        self.dt = dt
        self.policy = load_policy(self.config.policy_path)
        self._params = self.policy.as_jax()
        self._ph = ph
        self.mx = gm.put_go1()
        self.template = ph.template_data()
        self._step_jit = None

    # ---- the body interface -----------------------------------------------------------------
    def reset(self, key: jax.Array, pose: jax.Array) -> Go1State:
        del key
        pose = jnp.asarray(pose, jnp.float32)
        data = self._ph.place(self.template, pose[0], pose[1], pose[2])
        return Go1State(data=data, last_action=jnp.zeros(12, jnp.float32), fallen=jnp.zeros((), bool),
                        pose=pose, vel=jnp.zeros(3, jnp.float32))

    def step(self, s: Go1State, command: jax.Array) -> Go1State:
        from navlab.sim.bodies.go1_weights import policy_action

        ph = self._ph
        c = self.config
        command = jnp.asarray(command, jnp.float32)
        obs = ph.proprioception(s.data.qpos, s.data.qvel, s.last_action, command)
        action = jnp.clip(policy_action(self._params, obs), -1.0, 1.0)
        action = jnp.where(jnp.isfinite(action), action, 0.0)
        new = ph.pd_substeps(self.mx, s.data, action)
        finite = jnp.all(jnp.isfinite(new.qpos)) & jnp.all(jnp.isfinite(new.qvel))
        data = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, s.data)
        qpos, qvel = data.qpos, data.qvel
        fell = ph.fell(qpos, qvel, c.min_height, c.max_tilt_deg) | ~finite
        pose_new = jnp.stack([qpos[0], qpos[1], ph.yaw_of(qpos[3:7])]).astype(jnp.float32)
        vel_new = ph.body_velocity(qpos, qvel).astype(jnp.float32)
        ok_pose = jnp.all(jnp.isfinite(pose_new))
        ok_vel = jnp.all(jnp.isfinite(vel_new))
        return Go1State(data=data, last_action=action, fallen=s.fallen | fell,
                        pose=jnp.where(ok_pose, pose_new, s.pose), vel=jnp.where(ok_vel, vel_new, s.vel))

    def pose(self, s: Go1State) -> jax.Array:
        return s.pose

    def velocity(self, s: Go1State) -> jax.Array:
        return s.vel

    def fallen(self, s: Go1State) -> jax.Array:
        finite = jnp.all(jnp.isfinite(s.data.qpos)) & jnp.all(jnp.isfinite(s.data.qvel))
        return s.fallen | ~finite

    # ---- eager entry points -----------------------------------------------------------------
    def check_command(self, command: Any) -> np.ndarray:
        """Raise CommandRangeError unless ``command`` [..., 3] is finite and inside the ranges."""
        c = self.config
        cmd = np.asarray(command, np.float64)
        if cmd.shape[-1:] != (3,):
            raise CommandRangeError(f"command shape {cmd.shape} must end in 3 (vx, vy, vyaw)")
        names = ("vx", "vy", "vyaw")
        ranges = (c.vx_range, c.vy_range, c.vyaw_range)
        for i, (n, (lo, hi)) in enumerate(zip(names, ranges)):
            v = cmd[..., i]
            bad = ~np.isfinite(v) | (v < lo) | (v > hi)
            if np.any(bad):
                raise CommandRangeError(
                    f"command {n} = {float(v[bad].ravel()[0])!r} is outside [{lo}, {hi}] "
                    f"({'m/s' if i < 2 else 'rad/s'}); valid: vx in {c.vx_range}, vy in {c.vy_range}, "
                    f"vyaw in {c.vyaw_range}. Inside NavEnv (jit) commands are clipped to these ranges.")
        return cmd.astype(np.float32)

    def step_checked(self, s: Go1State, command: Any) -> Go1State:
        """Eager ``step`` for one body state: checks the command's range first, then runs the jitted step."""
        cmd = self.check_command(command)
        if self._step_jit is None:
            self._step_jit = jax.jit(self.step)
        return self._step_jit(s, jnp.asarray(cmd))

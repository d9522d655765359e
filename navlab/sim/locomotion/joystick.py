"""Flat-floor joystick task for the Go1 in MJX: track a body-frame velocity command.

Pure functions (MuJoCo Playground ``go1/joystick.py`` style), jit / vmap-able::

    env = JoystickEnv(default_joystick_config())
    s = jax.vmap(env.reset)(keys)          # [B]
    s = jax.vmap(env.step)(s, actions)     # actions [B, 12] in [-1, 1]; auto-resets finished envs

Spec (per environment):
- action [12] in [-1, 1]: joint targets = standing pose + 0.5 · action (``physics``), 5 × 0.004 s
  physics steps of PD control per 50 Hz step.
- obs [48]: ``physics.proprioception`` with additive uniform noise (scales ``noise_*``, Playground's).
- critic_obs [61]: the noise-free 48 + trunk height, world-frame linear velocity (3), foot contacts
  (4), foot air times (4), phase of the command timer (1) (privileged critic, Playground style).
- command [3] (vx, vy, vyaw): sampled at reset and every ``resample_steps`` steps: with probability
  ``p_zero`` all zero (stand), ``p_yaw`` pure yaw (turn in place), else uniform over
  vx ∈ [0, 1.5], vy ∈ [-0.6, 0.6], vyaw ∈ [-1.2, 1.2].
- reward [] = clip(Σ scale · term · dt, 0, ∞) (Playground's Go1 joystick), terms in
  ``metrics["reward/<term>"]``: tracking_lin_vel exp(−|c_xy − v_xy|²/σ), tracking_ang_vel
  exp(−(c_yaw − ω_z)²/σ), lin_vel_z v_z², ang_vel_xy |ω_xy|², orientation |g_xy|², torques |τ|²,
  action_rate |a − a_prev|², pose exp(−Σ w (q − q₀)²), stand_still |q − q₀|₁ when the command is
  zero, feet_air_time Σ (t_air − 0.1) at touchdown when moving, feet_slip Σ contact · |v_foot,xy|²,
  termination (1 on a fall).
- termination: ``physics.fell`` (height < 0.15 m, tilt > 60°, non-finite); truncation after
  ``episode_steps`` (1000 = 20 s). ``step`` auto-resets: a finished env restarts in place, with
  ``done`` / ``truncated`` describing the transition and ``final_critic_obs`` the terminal critic
  observation (for bootstrapping a truncation).
- metrics also hold the absolute tracking errors ``err/vx``, ``err/vy``, ``err/vyaw`` (heading frame;
  0 on a falling step) and ``fall``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from navlab.sim.bodies import go1_model as gm
from navlab.sim.bodies import go1_physics as ph
from navlab.sim.struct import pytree_dataclass

CRITIC_DIM = ph.OBS_DIM + 13
FOOT_CONTACT_EPS = 0.004  # a foot touches when its sphere's lowest point is within this of the floor [m]


@dataclasses.dataclass(frozen=True)
class RewardScales:
    """Playground Go1 joystick scales (``default_config().reward_config.scales``)."""

    tracking_lin_vel: float = 1.0
    tracking_ang_vel: float = 0.5
    lin_vel_z: float = -0.5
    ang_vel_xy: float = -0.05
    orientation: float = -5.0
    torques: float = -0.0002
    action_rate: float = -0.01
    pose: float = 0.5
    stand_still: float = -1.0
    feet_air_time: float = 0.1
    feet_slip: float = -0.1
    termination: float = -1.0


@dataclasses.dataclass(frozen=True)
class JoystickConfig:
    episode_steps: int = 1000
    resample_steps: int = 500
    p_zero: float = 0.1
    p_yaw: float = 0.1
    tracking_sigma: float = 0.25
    noise_level: float = 1.0
    noise_linvel: float = 0.1
    noise_gyro: float = 0.2
    noise_gravity: float = 0.05
    noise_joint_pos: float = 0.03
    noise_joint_vel: float = 1.5
    reset_joint_noise: float = 0.05
    pose_weights: tuple[float, float, float] = (1.0, 1.0, 0.1)
    rewards: RewardScales = RewardScales()

    def replace(self, **kw: Any) -> "JoystickConfig":
        return dataclasses.replace(self, **kw)


def default_joystick_config() -> JoystickConfig:
    return JoystickConfig()


@pytree_dataclass
class JoystickState:
    """data: mjx.Data; obs [48]; critic_obs [61]; reward []; done [] (terminated or truncated);
    truncated []; command [3]; last_action [12]; air_time [4] s; feet_xy [4, 2] world; t [] steps in
    episode; cmd_t [] steps since the command was sampled; key; metrics dict of []; final_critic_obs
    [61]."""

    data: Any
    obs: jax.Array
    critic_obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    command: jax.Array
    last_action: jax.Array
    air_time: jax.Array
    feet_xy: jax.Array
    t: jax.Array
    cmd_t: jax.Array
    key: jax.Array
    metrics: dict
    final_critic_obs: jax.Array


METRIC_KEYS = tuple(f"reward/{f.name}" for f in dataclasses.fields(RewardScales)) + (
    "err/vx", "err/vy", "err/vyaw", "fall")


def sample_command(key: jax.Array, config: JoystickConfig) -> jax.Array:
    """[3] command: zero w.p. p_zero, pure yaw w.p. p_yaw, else uniform over the ranges."""
    k_u, k_kind = jax.random.split(key)
    low, high = jnp.asarray(ph.CMD_LOW), jnp.asarray(ph.CMD_HIGH)
    u = jax.random.uniform(k_u, (3,), minval=low, maxval=high)
    r = jax.random.uniform(k_kind)
    yaw_only = u * jnp.asarray([0.0, 0.0, 1.0])
    return jnp.where(r < config.p_zero, jnp.zeros(3), jnp.where(r < config.p_zero + config.p_yaw, yaw_only, u))


class JoystickEnv:
    """The joystick task (module docstring). Holds the mjx.Model and a template mjx.Data."""

    observation_size = ph.OBS_DIM
    critic_observation_size = CRITIC_DIM
    action_size = ph.ACTION_DIM

    def __init__(self, config: JoystickConfig | None = None):
        self.config = config or default_joystick_config()
        m = gm.go1_model()
        self.mx = gm.put_go1()
        self.template = ph.template_data()
        self.foot_geoms = jnp.asarray([m.geom(f"{leg}_foot").id for leg in gm.LEGS])
        self.dt = ph.CTRL_DT

    # ---- helpers ----------------------------------------------------------------------------
    def _feet(self, data) -> tuple[jax.Array, jax.Array]:
        pos = data.geom_xpos[self.foot_geoms]  # [4, 3]
        contact = pos[:, 2] - gm.FOOT_RADIUS < FOOT_CONTACT_EPS
        return pos[:, :2], contact

    def _critic(self, obs_clean, data, contact, air_time, cmd_t) -> jax.Array:
        phase = (cmd_t / self.config.resample_steps)[None]
        extra = jnp.concatenate([data.qpos[2:3], data.qvel[0:3]])
        extra = jnp.clip(jnp.where(jnp.isfinite(extra), extra, 0.0), -ph.OBS_CLIP, ph.OBS_CLIP)
        return jnp.concatenate([obs_clean, extra, contact.astype(jnp.float32),
                                jnp.minimum(air_time, 10.0), phase]).astype(jnp.float32)

    def _noisy(self, obs: jax.Array, key: jax.Array) -> jax.Array:
        c = self.config
        scale = jnp.concatenate([
            jnp.full(3, c.noise_linvel), jnp.full(3, c.noise_gyro), jnp.full(3, c.noise_gravity),
            jnp.full(12, c.noise_joint_pos), jnp.full(12, c.noise_joint_vel), jnp.zeros(15)]) * c.noise_level
        return obs + scale * jax.random.uniform(key, obs.shape, minval=-1.0, maxval=1.0)

    # ---- reset ------------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> JoystickState:
        c = self.config
        k_cmd, k_yaw, k_q, k_noise, key = jax.random.split(key, 5)
        yaw = jax.random.uniform(k_yaw, minval=-jnp.pi, maxval=jnp.pi)
        dq = jax.random.uniform(k_q, (12,), minval=-c.reset_joint_noise, maxval=c.reset_joint_noise)
        data = ph.place(self.template, jnp.zeros(()), jnp.zeros(()), yaw, dq)
        command = sample_command(k_cmd, c)
        last_action = jnp.zeros(12, jnp.float32)
        clean = ph.proprioception(data.qpos, data.qvel, last_action, command)
        feet0, _ = self._feet(self.template)  # standing robot at the origin, heading 0
        cy, sy = jnp.cos(yaw), jnp.sin(yaw)
        feet_xy = jnp.stack(
            [cy * feet0[:, 0] - sy * feet0[:, 1], sy * feet0[:, 0] + cy * feet0[:, 1]], axis=-1)
        air = jnp.zeros(4, jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        t0 = jnp.zeros((), jnp.int32)
        critic = self._critic(clean, data, jnp.ones(4, bool), air, t0)
        return JoystickState(
            data=data, obs=self._noisy(clean, k_noise), critic_obs=critic, reward=zero,
            done=jnp.zeros((), bool), truncated=jnp.zeros((), bool), command=command,
            last_action=last_action, air_time=air, feet_xy=feet_xy, t=t0, cmd_t=t0, key=key,
            metrics={k: zero for k in METRIC_KEYS}, final_critic_obs=critic)

    # ---- step -------------------------------------------------------------------------------
    def step(self, s: JoystickState, action: jax.Array) -> JoystickState:
        """One 50 Hz step (module docstring); auto-resets where the episode ended."""
        c = self.config
        action = jnp.clip(action, -1.0, 1.0)
        data = ph.pd_substeps(self.mx, s.data, action)
        qpos, qvel = data.qpos, data.qvel
        feet_xy, contact = self._feet(data)
        fell = ph.fell(qpos, qvel)

        # --- reward terms (Playground go1/joystick.py, unscaled)
        lin = ph.local_linvel(qpos, qvel)
        gyro = qvel[3:6]
        grav = ph.gravity_body(qpos)
        cmd = s.command
        vel = ph.body_velocity(qpos, qvel)
        q_err = qpos[7:19] - jnp.asarray(gm.STAND_QPOS)
        moving = jnp.linalg.norm(cmd) > 0.1
        first_contact = (s.air_time > 0.0) & contact
        air_time = s.air_time + self.dt
        foot_vel = (feet_xy - s.feet_xy) / self.dt
        torque = data.actuator_force
        w = jnp.asarray(c.pose_weights * 4)
        terms = {
            "tracking_lin_vel": jnp.exp(-jnp.sum((cmd[:2] - lin[:2]) ** 2) / c.tracking_sigma),
            "tracking_ang_vel": jnp.exp(-((cmd[2] - gyro[2]) ** 2) / c.tracking_sigma),
            "lin_vel_z": lin[2] ** 2,
            "ang_vel_xy": jnp.sum(gyro[:2] ** 2),
            "orientation": jnp.sum(grav[:2] ** 2),
            "torques": jnp.sum(torque ** 2),
            "action_rate": jnp.sum((action - s.last_action) ** 2),
            "pose": jnp.exp(-jnp.sum(w * q_err ** 2)),
            "stand_still": jnp.sum(jnp.abs(q_err)) * (jnp.linalg.norm(cmd) < 0.01),
            "feet_air_time": jnp.sum((air_time - 0.1) * first_contact) * moving,
            "feet_slip": jnp.sum(contact * jnp.sum(foot_vel ** 2, axis=-1)),
            "termination": fell.astype(jnp.float32),
        }
        terms = {k: jnp.where(jnp.isfinite(v), v, 0.0) for k, v in terms.items()}
        sc = c.rewards
        reward = jnp.clip(sum(getattr(sc, k) * v for k, v in terms.items()) * self.dt, 0.0, 1e4)
        air_time = jnp.where(contact, 0.0, air_time)

        # --- command resampling, episode end, observations
        t = s.t + 1
        cmd_t = s.cmd_t + 1
        key, k_cmd, k_noise, k_reset = jax.random.split(s.key, 4)
        resample = cmd_t >= c.resample_steps
        command = jnp.where(resample, sample_command(k_cmd, c), cmd)
        cmd_t = jnp.where(resample, 0, cmd_t)
        truncated = (t >= c.episode_steps) & ~fell
        done = fell | truncated
        clean = ph.proprioception(qpos, qvel, action, command)
        critic = self._critic(clean, data, contact, air_time, cmd_t)
        metrics = {f"reward/{k}": v for k, v in terms.items()}
        err = jnp.where(fell, 0.0, jnp.abs(vel - cmd))  # a falling step's velocity is meaningless
        metrics.update({"err/vx": err[0], "err/vy": err[1], "err/vyaw": err[2],
                        "fall": fell.astype(jnp.float32)})
        nxt = s.replace(data=data, obs=self._noisy(clean, k_noise), critic_obs=critic, reward=reward,
                        done=done, truncated=truncated, command=command, last_action=action,
                        air_time=air_time, feet_xy=feet_xy, t=t, cmd_t=cmd_t, key=key, metrics=metrics,
                        final_critic_obs=critic)

        # --- auto-reset (Brax AutoResetWrapper): finished envs restart in place
        fresh = self.reset(k_reset)
        sel = lambda a, b: jnp.where(done, a, b)
        out = jax.tree_util.tree_map(sel, fresh, nxt)
        return out.replace(reward=reward, done=done, truncated=truncated, metrics=metrics,
                           final_critic_obs=critic)

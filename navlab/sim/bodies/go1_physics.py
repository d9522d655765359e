"""What the joystick training env and the ``go1`` body share: proprioception, PD substeps, fall test.

Conventions (MuJoCo free joint): qpos[0:3] trunk position (world), qpos[3:7] trunk quaternion
(w, x, y, z), qpos[7:19] joints (FR, FL, RR, RL × hip, thigh, calf); qvel[0:3] trunk linear velocity
in the world frame, qvel[3:6] trunk angular velocity in the body frame, qvel[6:18] joint velocities.
Everything is computed from qpos / qvel directly (no MuJoCo sensors: fewer computations per step).

Proprioception [48] (MuJoCo Playground Go1 joystick layout):
    [0:3]   body-frame linear velocity (m/s)    [3:6]   gyro = body angular velocity (rad/s)
    [6:9]   gravity direction in the body frame [9:21]  joint positions − standing pose (rad)
    [21:33] joint velocities (rad/s)            [33:45] last action (unitless, [-1, 1])
    [45:48] command (vx, vy, vyaw)
Action [12] in [-1, 1]: joint targets = standing pose + ACTION_SCALE · action, PD (Kp 35, Kd 0.5)
over N_SUBSTEPS physics steps of 0.004 s = one 50 Hz control step.

Fall (ours; documented limits): trunk height below MIN_HEIGHT = 0.15 m (the trunk stands at about
0.23–0.28 m; the legs do not collide, so a fallen trunk sinks through the floor) or tilt — the angle
between the trunk's z axis and the world's — beyond MAX_TILT_DEG = 60°, or any non-finite qpos/qvel.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from navlab.sim.bodies import go1_model as gm

OBS_DIM = 48
ACTION_DIM = 12
ACTION_SCALE = 0.5
N_SUBSTEPS = 5
CTRL_DT = gm.TIMESTEP * N_SUBSTEPS
MIN_HEIGHT = 0.15
MAX_TILT_DEG = 60.0
OBS_CLIP = 100.0  # ours: joint velocities of a standing / walking Go1 stay well below 30 rad/s
# Command ranges the policy is trained over (navlab's envelope: docs/architecture.md §8).
CMD_LOW = (0.0, -0.6, -1.2)
CMD_HIGH = (1.5, 0.6, 1.2)


def quat_rotate_inverse(q: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate world vector v [3] into the frame of unit quaternion q [4] (w, x, y, z): R(q)^T v."""
    w, xyz = q[0], q[1:]
    t = 2.0 * jnp.cross(xyz, v)
    return v - w * t + jnp.cross(xyz, t)


def yaw_of(q: jax.Array) -> jax.Array:
    """Heading [] rad of quaternion q [4] (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)])


def local_linvel(qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    return quat_rotate_inverse(qpos[3:7], qvel[0:3])


def gravity_body(qpos: jax.Array) -> jax.Array:
    return quat_rotate_inverse(qpos[3:7], jnp.asarray([0.0, 0.0, -1.0], qpos.dtype))


def proprioception(qpos: jax.Array, qvel: jax.Array, last_action: jax.Array,
                   command: jax.Array) -> jax.Array:
    """The 48-D observation (layout in the module docstring), float32, clipped to ±OBS_CLIP and with
    non-finite entries set to 0 (a state blown up by a fall must not reach the network as NaN/1e9)."""
    obs = jnp.concatenate([
        local_linvel(qpos, qvel), qvel[3:6], gravity_body(qpos),
        qpos[7:19] - jnp.asarray(gm.STAND_QPOS), qvel[6:18], last_action, command,
    ]).astype(jnp.float32)
    return jnp.clip(jnp.where(jnp.isfinite(obs), obs, 0.0), -OBS_CLIP, OBS_CLIP)


def body_velocity(qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """(vx, vy, vyaw) in the heading frame [3]: planar velocity rotated by −yaw, world yaw rate."""
    yaw = yaw_of(qpos[3:7])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    vx = c * qvel[0] + s * qvel[1]
    vy = -s * qvel[0] + c * qvel[1]
    # world-frame angular velocity z = (R ω_body)_z
    q = qpos[3:7]
    w, x, y, z = q[0], q[1], q[2], q[3]
    r_z = jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
    return jnp.stack([vx, vy, jnp.dot(r_z, qvel[3:6])])


def up_z(qpos: jax.Array) -> jax.Array:
    """cos(tilt): z component of the trunk's z axis in the world frame."""
    x, y = qpos[4], qpos[5]
    return 1.0 - 2.0 * (x * x + y * y)


def fell(qpos: jax.Array, qvel: jax.Array, min_height: float = MIN_HEIGHT,
         max_tilt_deg: float = MAX_TILT_DEG) -> jax.Array:
    """[] bool: height below min_height, tilt beyond max_tilt_deg, or a non-finite state."""
    finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
    low = qpos[2] < min_height
    tilted = up_z(qpos) < math.cos(math.radians(max_tilt_deg))
    return ~finite | low | tilted


def pd_substeps(mx, data, action: jax.Array, n_substeps: int = N_SUBSTEPS):
    """Set joint targets from action [12] and run n_substeps MJX physics steps -> new mjx.Data."""
    mjx = gm.import_mjx()
    target = jnp.asarray(gm.STAND_QPOS) + ACTION_SCALE * action
    target = jnp.clip(target, jnp.asarray(gm.JOINT_LOW), jnp.asarray(gm.JOINT_HIGH))
    data = data.replace(ctrl=target)

    def one(d, _):
        return mjx.step(mx, d), None

    data, _ = jax.lax.scan(one, data, None, length=n_substeps)
    return data


def template_data(mx=None):
    """An mjx.Data of the standing robot at the origin, forward kinematics done (by C MuJoCo, then
    ``mjx.put_data``: compiling ``mjx.forward`` for this one call would cost seconds)."""
    import mujoco

    mjx = gm.import_mjx()
    m = gm.go1_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    return mjx.put_data(m, d)


def place(data, x: jax.Array, y: jax.Array, yaw: jax.Array, joint_offset: jax.Array | None = None):
    """The template data moved to planar pose (x, y, yaw), zero velocity (optionally joints offset)."""
    qpos = data.qpos
    joints = qpos[7:19] if joint_offset is None else qpos[7:19] + joint_offset
    qpos = jnp.concatenate([jnp.stack([x, y, qpos[2]]), yaw_quat(yaw), joints]).astype(data.qpos.dtype)
    return data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel))

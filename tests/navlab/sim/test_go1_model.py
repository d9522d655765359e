"""The generated Go1 model: contacts, standing, and the shared physics helpers (C MuJoCo, fast)."""

import math

import jax.numpy as jnp
import mujoco
import numpy as np

from navlab.sim.bodies import go1_model as gm
from navlab.sim.bodies import go1_physics as ph


def test_only_foot_floor_pairs_can_collide():
    m = gm.go1_model()
    colliding = [i for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    names = sorted(m.geom(i).name for i in colliding)
    assert names == sorted(["floor"] + [f"{leg}_foot" for leg in gm.LEGS])
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    d.qpos[2] -= 0.01  # press the feet into the floor
    mujoco.mj_forward(m, d)
    pairs = {tuple(sorted((m.geom(d.contact.geom1[i]).name, m.geom(d.contact.geom2[i]).name)))
             for i in range(d.ncon)}
    assert pairs == {tuple(sorted(("floor", f"{leg}_foot"))) for leg in gm.LEGS}
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and m.opt.iterations == 1
    assert m.opt.timestep == 0.004 and m.nu == 12
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 35.0)
    np.testing.assert_allclose(m.dof_damping[6:], 0.5)


def test_published_figures():
    m = gm.go1_model()
    # 5.204 + 4 × (0.68 + 1.009 + 0.195862) kg (Menagerie go1.xml)
    assert math.isclose(m.body_mass.sum(), 5.204 + 4 * (0.68 + 1.009 + 0.195862), rel_tol=1e-6)
    np.testing.assert_allclose(m.jnt_range[1:4], [[-0.863, 0.863], [-0.686, 4.501], [-2.818, -0.888]])
    np.testing.assert_allclose(m.actuator_forcerange[:3, 1], [23.7, 23.7, 35.55])


def test_standing_pose_under_zero_action_stays_standing_for_1s():
    m = gm.go1_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    heights = []
    for _ in range(250):  # 1 s of 0.004 s steps, targets = standing pose (action 0)
        d.ctrl[:] = gm.STAND_QPOS
        mujoco.mj_step(m, d)
        heights.append(d.qpos[2])
    assert min(heights) > 0.20  # settles at about 0.23 m under Kp 35 (fall limit 0.15 m)
    assert not bool(ph.fell(jnp.asarray(d.qpos), jnp.asarray(d.qvel)))
    assert abs(np.asarray(ph.up_z(jnp.asarray(d.qpos)))) > math.cos(math.radians(15))


def test_frames_and_fall_test():
    q = jnp.asarray([0.0, 0.0, 0.25, math.cos(0.5), 0.0, 0.0, math.sin(0.5)] + [0.0] * 12)  # yaw 1 rad
    assert math.isclose(float(ph.yaw_of(q[3:7])), 1.0, abs_tol=1e-6)
    np.testing.assert_allclose(ph.gravity_body(q), [0, 0, -1], atol=1e-6)
    qv = jnp.zeros(18).at[0].set(math.cos(1.0)).at[1].set(math.sin(1.0)).at[5].set(0.3)  # 1 m/s along heading
    np.testing.assert_allclose(ph.body_velocity(q, qv), [1.0, 0.0, 0.3], atol=1e-6)
    np.testing.assert_allclose(ph.local_linvel(q, qv), [1.0, 0.0, 0.0], atol=1e-6)
    assert not bool(ph.fell(q, qv))
    assert bool(ph.fell(q.at[2].set(0.1), qv))  # below 0.15 m
    tilt = jnp.asarray([math.cos(0.6), math.sin(0.6), 0.0, 0.0])  # roll 1.2 rad ≈ 69° > 60°
    assert bool(ph.fell(q.at[3:7].set(tilt), qv))
    assert bool(ph.fell(q.at[8].set(jnp.nan), qv))
    obs = ph.proprioception(q.at[8].set(jnp.nan), qv.at[7].set(1e9), jnp.zeros(12), jnp.zeros(3))
    assert obs.shape == (48,) and bool(jnp.all(jnp.isfinite(obs))) and float(jnp.max(obs)) <= ph.OBS_CLIP


def test_mjx_import_writes_nothing_to_stdout():
    """mjx prints 'Failed to import warp' to stdout without warp-lang; a stdio MCP stream must stay clean."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    code = "from navlab.sim.bodies.go1_model import put_go1; put_go1(); print('', end='')"
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120,
                       env={**__import__("os").environ, "PYTHONPATH": str(root), "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""

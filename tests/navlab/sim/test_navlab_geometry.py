import math

import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim import forest, lidar
from navlab.sim.config import default_config

CFG = default_config()


def trees_of(*xy, m=8):
    t = np.full((m, 2), forest.FAR, np.float32)
    if xy:
        t[: len(xy)] = xy
    return jnp.asarray(t)


def test_ray_hits_circle_front_surface():
    # tree at (15, 10) r 0.3; robot at (10, 10) yaw 0: beam 0 hits at 5 - 0.3 = 4.7 m
    r = lidar.cast(jnp.array([10.0, 10.0]), jnp.float32(0.0), trees_of((15.0, 10.0)), CFG)
    assert float(r[0]) == pytest.approx(4.7, abs=1e-5)
    # beam 16 points +y (90 deg): nothing within 10 m (wall at 20 m) -> max range
    assert float(r[16]) == pytest.approx(10.0)


def test_walls_and_yaw():
    # at (1, 15) facing -x (yaw pi): wall at x = 0 is 1 m ahead in beam 0
    r = lidar.cast(jnp.array([1.0, 15.0]), jnp.float32(math.pi), trees_of(), CFG)
    assert float(r[0]) == pytest.approx(1.0, abs=1e-5)
    # beam 32 (behind) looks at +x: 29 m -> clipped to 10
    assert float(r[32]) == pytest.approx(10.0)
    # diagonal in a corner: at (0.5, 0.5), beam pointing to (-1, -1)/sqrt2 hits a wall at 0.5 sqrt 2
    r = lidar.cast(jnp.array([0.5, 0.5]), jnp.float32(-3 * math.pi / 4), trees_of(), CFG)
    assert float(r[0]) == pytest.approx(0.5 * math.sqrt(2), abs=1e-5)


def test_tree_behind_not_seen_and_padding_ignored():
    r = lidar.cast(jnp.array([10.0, 10.0]), jnp.float32(0.0), trees_of((8.0, 10.0)), CFG)
    assert float(r[0]) == pytest.approx(10.0)
    assert float(r[32]) == pytest.approx(1.7, abs=1e-5)


def test_collisions_with_trees_and_walls():
    t = trees_of((10.0, 10.0))
    assert bool(forest.collides(jnp.array([10.59, 10.0]), t, CFG))
    assert not bool(forest.collides(jnp.array([10.61, 10.0]), t, CFG))
    assert bool(forest.collides(jnp.array([0.29, 5.0]), t, CFG))
    assert bool(forest.collides(jnp.array([5.0, 29.75]), t, CFG))
    assert not bool(forest.collides(jnp.array([0.31, 29.69]), t, CFG))


def test_mujoco_multiray_agrees_on_cylinders():
    mujoco = pytest.importorskip("mujoco")
    rng = np.random.default_rng(3)
    xy = rng.uniform(1.0, 29.0, size=(40, 2))
    geoms = "".join(f'<geom type="cylinder" pos="{x} {y} 0.5" size="0.3 0.5"/>' for x, y in xy)
    walls = ('<geom type="box" pos="-0.5 15 0.5" size="0.5 16 0.5"/><geom type="box" pos="30.5 15 0.5" size="0.5 16 0.5"/>'
             '<geom type="box" pos="15 -0.5 0.5" size="16 0.5 0.5"/><geom type="box" pos="15 30.5 0.5" size="16 0.5 0.5"/>')
    m = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{geoms}{walls}</worldbody></mujoco>")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    trees = jnp.asarray(np.concatenate([xy, np.full((8, 2), forest.FAR)]).astype(np.float32))
    n = 0
    for _ in range(12):
        p = rng.uniform(1.0, 29.0, size=2)
        if np.min(np.linalg.norm(xy - p, axis=1)) < 0.7:
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        ang = yaw + 2 * np.pi * np.arange(64) / 64
        vec = np.stack([np.cos(ang), np.sin(ang), np.zeros(64)], 1).ravel()
        dist = np.zeros(64); gid = np.zeros(64, np.int32)
        mujoco.mj_multiRay(m, d, np.array([p[0], p[1], 0.5]), vec, None, 1, -1, gid, dist, None, 64, 100.0)
        ref = np.minimum(np.where(dist < 0, 1e9, dist), 10.0)
        got = np.asarray(lidar.cast(jnp.asarray(p, jnp.float32), jnp.float32(yaw), trees, CFG), np.float64)
        np.testing.assert_allclose(got, ref, atol=1e-4)
        n += 1
    assert n >= 5

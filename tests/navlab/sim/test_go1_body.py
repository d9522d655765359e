"""The go1 body: interface under jit + vmap, NavEnv on it, and every bad input (policy file, command,
NaN state). Uses a freshly initialised policy file whose record says it is untrained (it stands)."""

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab import default_config, make_env
from navlab.sim.bodies import make_body
from navlab.sim.bodies.go1 import Go1Config
from navlab.sim.errors import CommandRangeError, Go1PolicyError
from navlab.sim.bodies import go1_weights as wlib

pytestmark = pytest.mark.slow  # each test compiles its own programs: minutes in all on 2 cores


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("go1") / wlib.POLICY_FILE
    wlib.save_policy(path, wlib.untrained_policy(seed=0, hidden=(64, 64)))
    return path


@pytest.fixture(scope="module")
def body(policy_path):
    return make_body("go1", Go1Config(policy_path=str(policy_path)))


@pytest.fixture(scope="module")
def go1_env(policy_path):
    return make_env(default_config().replace(body="go1", max_trees=80),
                    body_config=Go1Config(policy_path=str(policy_path)))


def test_untrained_file_round_trips_and_says_so(policy_path):
    p = wlib.load_policy(policy_path)
    assert p.record["trained"] is False
    assert [l["w"].shape for l in p.layers] == [(48, 64), (64, 64), (64, 12)]


def test_body_functions_jit_and_vmap(body):
    poses = jnp.asarray([[1.0, 2.0, 0.5], [-3.0, 4.0, -2.0]])
    s = jax.jit(jax.vmap(body.reset))(jax.random.split(jax.random.PRNGKey(0), 2), poses)
    np.testing.assert_allclose(jax.vmap(body.pose)(s), poses, atol=1e-6)
    step = jax.jit(jax.vmap(body.step))
    cmd = jnp.zeros((2, 3))
    for _ in range(10):
        s = step(s, cmd)
    pose = jax.vmap(body.pose)(s)
    assert pose.shape == (2, 3) and bool(jnp.all(jnp.isfinite(pose)))
    np.testing.assert_allclose(pose[:, :2], poses[:, :2], atol=0.05)  # the near-zero policy stands
    assert jax.vmap(body.velocity)(s).shape == (2, 3)
    assert not bool(jnp.any(jax.vmap(body.fallen)(s)))
    assert float(jnp.min(s.data.qpos[:, 2])) > 0.2


def test_nan_state_is_a_recorded_fall_with_finite_pose(body, go1_env):
    s = jax.jit(body.reset)(jax.random.PRNGKey(0), jnp.asarray([1.0, 2.0, 0.3]))
    bad = s.replace(data=s.data.replace(qpos=s.data.qpos.at[8].set(jnp.nan)))
    assert bool(body.fallen(bad))
    nxt = jax.jit(body.step)(bad, jnp.asarray([0.5, 0.0, 0.0]))
    assert bool(body.fallen(nxt))
    assert bool(jnp.all(jnp.isfinite(body.pose(nxt)))) and bool(jnp.all(jnp.isfinite(body.velocity(nxt))))
    # inside the env: the episode ends with outcome FALL and the observation stays finite
    from navlab.sim.env import FALL

    st = jax.jit(go1_env.reset)(jax.random.PRNGKey(1))
    st = st.replace(body=st.body.replace(data=st.body.data.replace(qvel=st.body.data.qvel.at[0].set(jnp.inf))))
    st = jax.jit(go1_env.step)(st, jnp.asarray([0.5, 0.0, 0.0]))
    assert int(st.outcome) == FALL and bool(st.done)
    assert bool(jnp.all(jnp.isfinite(st.obs)))


def test_navenv_on_go1_runs_with_finite_obs_and_the_expert(go1_env):
    from navlab.sim.config import default_planner_config
    from navlab.sim.env import NavEnv
    from navlab.sim.expert import make_expert

    env = NavEnv(go1_env.config, default_planner_config(), privileged=True,
                 body_config=go1_env.body.config)
    act = make_expert(env)
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), 2))

    @jax.jit
    def go(s):
        def one(s, _):
            cmd = jax.vmap(act)(s)
            return jax.vmap(env.step_frozen)(s, cmd), cmd
        return jax.lax.scan(one, s, None, length=10)

    s, cmds = go(s)
    assert bool(jnp.all(jnp.isfinite(s.obs))) and s.obs.shape == (2, 75)
    assert bool(jnp.all(jnp.isfinite(cmds))) and float(jnp.max(cmds[..., 0])) > 0.0
    assert int(jnp.min(s.t)) >= 1


def test_step_autoreset_on_go1(go1_env):
    s = jax.jit(go1_env.reset)(jax.random.PRNGKey(3))
    s = jax.jit(go1_env.step_autoreset)(s, jnp.asarray([0.3, 0.0, 0.2]), jax.random.PRNGKey(4))
    assert bool(jnp.all(jnp.isfinite(s.obs))) and int(s.t) == 1


def test_out_of_range_command_eager_check_names_the_range(body):
    s = jax.jit(body.reset)(jax.random.PRNGKey(0), jnp.zeros(3))
    with pytest.raises(CommandRangeError, match=r"vx = 2\.0.*\[0\.0, 1\.5\]"):
        body.step_checked(s, [2.0, 0.0, 0.0])
    with pytest.raises(CommandRangeError, match="vyaw"):
        body.check_command(np.asarray([[0.5, 0.0, 0.0], [0.5, 0.0, -1.3]]))
    with pytest.raises(CommandRangeError, match="vy"):
        body.check_command([0.5, float("nan"), 0.0])
    nxt = body.step_checked(s, [0.5, 0.0, 0.0])
    assert bool(jnp.all(jnp.isfinite(body.pose(nxt))))


def test_missing_policy_file_is_a_clear_error(tmp_path):
    with pytest.raises(Go1PolicyError, match="no Go1 locomotion policy file.*train-locomotion"):
        make_body("go1", Go1Config(policy_path=str(tmp_path / "absent.npz")))


def test_shipped_policy_is_trained_and_tracks_commands():
    """The package's policy file carries its training record and walks where it is told: body-frame
    velocity after 1.6 s and the pose displacement over the last second match the command."""
    record = wlib.load_policy().record
    assert record["trained"] is True and record["steps"] >= 10**8 and "H100" in record["device"]
    assert max(record["final_tracking"][k] for k in ("err_vx", "err_vy", "err_vyaw")) < 0.1
    body = make_body("go1")
    cmds = jnp.array([[1.0, 0.0, 0.0], [0.3, 0.4, 0.0], [0.0, 0.0, 1.0]], jnp.float32)
    step = jax.jit(jax.vmap(body.step))
    s = jax.vmap(body.reset)(jax.random.split(jax.random.PRNGKey(0), 3), jnp.zeros((3, 3)))
    poses = []
    for _ in range(130):
        s = step(s, cmds)
        poses.append(np.asarray(jax.vmap(body.pose)(s)))
    assert not np.asarray(jax.vmap(body.fallen)(s)).any()
    np.testing.assert_allclose(np.asarray(jax.vmap(body.velocity)(s)), np.asarray(cmds), atol=0.15)
    p = np.stack(poses)
    speed = np.linalg.norm(p[-1, :, :2] - p[-51, :, :2], axis=-1) / (50 * body.dt)
    yaw_rate = np.unwrap(p[:, 2, 2])
    assert abs(speed[0] - 1.0) < 0.15 and abs(speed[1] - 0.5) < 0.15
    assert abs((yaw_rate[-1] - yaw_rate[-51]) / (50 * body.dt) - 1.0) < 0.15


def test_truncated_and_corrupt_files_are_refused(policy_path, tmp_path):
    data = policy_path.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(Go1PolicyError, match="truncated or corrupt"):
        wlib.load_policy(cut)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(Go1PolicyError, match="truncated or corrupt"):
        wlib.load_policy(junk)


def _rewrite(src, dst, change):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    np.savez(dst, **arrays)


def test_wrong_shapes_and_tampering_are_refused(policy_path, tmp_path):
    wrong = tmp_path / "wrong.npz"
    _rewrite(policy_path, wrong, lambda a: a.__setitem__("w0", np.zeros((40, 64), np.float32)))
    with pytest.raises(Go1PolicyError, match=r"layer 0 has weight shape \(40, 64\)"):
        wlib.load_policy(wrong)
    out12 = tmp_path / "out.npz"

    def drop_last(a):
        a["w2"] = np.zeros((64, 8), np.float32)
        a["b2"] = np.zeros(8, np.float32)
    _rewrite(policy_path, out12, drop_last)
    with pytest.raises(Go1PolicyError, match="outputs 8 values"):
        wlib.load_policy(out12)
    tampered = tmp_path / "tampered.npz"
    _rewrite(policy_path, tampered, lambda a: a.__setitem__("b0", a["b0"] + 1.0))
    with pytest.raises(Go1PolicyError, match="sha256 mismatch"):
        wlib.load_policy(tampered)
    norecord = tmp_path / "norecord.npz"
    _rewrite(policy_path, norecord, lambda a: a.pop("record"))
    with pytest.raises(Go1PolicyError, match="no record"):
        wlib.load_policy(norecord)
    assert zipfile.is_zipfile(tampered)  # the refusal is about content, not the container
    assert json.loads(np.load(policy_path)["record"].tobytes())["trained"] is False

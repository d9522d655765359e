import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim import datasets, evaluation
from navlab.sim.errors import DatasetError, EpisodesError, PolicyError, DensityError

pytestmark = pytest.mark.slow  # each test compiles its own programs: minutes in all on 2 cores

# sha256 of the fixed evaluation episodes (6 densities x 100, NumPy PCG64 seed EVAL_SEED): the same on
# every backend and jax version; it changes only if the sampler, the seed or the padding changes.
FORESTS_HASH = "ce689d6c42417df8ed38c745cea4cab4a1024d137d972d48476295fcdd070f7e"


def test_composite_known_inputs():
    s = {0.01: 1.0, 0.02: 1.0, 0.04: 1.0, 0.08: 1.0, 0.12: 1.0, 0.16: 1.0}
    assert evaluation.composite(s) == pytest.approx(100.0)
    # (90 + 80 + 70 + 1.5*60 + 2*50 + 2.5*40) / 9 = 530 / 9
    s = {0.01: 0.9, 0.02: 0.8, 0.04: 0.7, 0.08: 0.6, 0.12: 0.5, 0.16: 0.4}
    assert evaluation.composite(s) == pytest.approx(530.0 / 9.0)


def test_forests_hash_pinned_and_deterministic():
    h = evaluation.forests_hash()
    assert h == evaluation.evaluation_set.__wrapped__()["hash"]
    assert h == FORESTS_HASH
    es = evaluation.evaluation_set()
    assert es["episodes"].start.shape == (600, 2)
    assert np.all(np.isfinite(es["expert_length"]))


def test_bad_evaluate_inputs():
    pol = lambda p, o: o[:3]
    with pytest.raises(EpisodesError):
        evaluation.evaluate(pol, None, episodes=0)
    with pytest.raises(EpisodesError):
        evaluation.evaluate(pol, None, episodes=-3)
    with pytest.raises(DensityError):
        evaluation.evaluate(pol, None, episodes=2, densities=(0.04, 0.6))
    with pytest.raises(PolicyError, match=r"shape \(4,\)"):
        evaluation.evaluate(lambda p, o: o[:4], None, episodes=2)


def test_nan_policy_fails_every_episode():
    r = evaluation.evaluate(lambda p, o: o[:3] * jnp.nan, None, episodes=2, densities=(0.04, 0.16))
    for v in r.per_density.values():
        assert v["invalid_action"] == 1.0 and v["success"] == 0.0
    assert len(r.eval_hash) == 64 and "per_density" in r.to_dict()
    # the JSON-ready view records keep: one {density: rate} map per named figure
    assert r.rates("success", "invalid_action") == {"success": {"0.04": 0.0, "0.16": 0.0},
                                                     "invalid_action": {"0.04": 1.0, "0.16": 1.0}}


def test_expert_small_sweep():
    r = evaluation.evaluate_expert(episodes=2, densities=(0.04, 0.16))
    for v in r.per_density.values():
        assert v["success"] == 1.0
        assert 0.9 < v["path_length_ratio"] < 1.5


@pytest.fixture(scope="module")
def small_ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds")
    m = datasets.generate_expert_dataset(1500, d, batch=4, chunk_size=600, segment=250)
    return d, m


def test_dataset_round_trip(small_ds):
    d, m = small_ds
    assert m["n_transitions"] == 1500 and [c["n"] for c in m["chunks"]] == [600, 600, 300]
    data = datasets.load_dataset(d)
    assert data["obs"].shape == (1500, 75) and data["next_obs"].shape == (1500, 75)
    assert data["waypoints"].shape == (1500, 10, 2) and data["reward_terms"].shape == (1500, 5)
    np.testing.assert_array_equal(data["obs"][1:5], data["next_obs"][0:4])  # same episode, consecutive
    assert np.all(data["action"][:, 0] >= 0)
    # whole episodes, contiguous and in order, each from t = 0; next_obs is the next row's obs
    ep, t = data["episode"], data["t"]
    new_ep = np.diff(ep) == 1
    assert ep[0] == 0 and np.all(new_ep | (np.diff(ep) == 0)) and np.all(t[np.r_[True, new_ep]] == 0)
    assert np.all(np.diff(t)[~new_ep] == 1)
    same = ~new_ep
    np.testing.assert_array_equal(data["obs"][1:][same], data["next_obs"][:-1][same])
    assert data["done"][np.r_[new_ep, False]].all()  # every episode but the (truncated) last ends done
    assert data["trees"].shape[0] == sum(len(np.unique(c)) for c in np.split(ep, [600, 1200]))
    # waypoints: the own position 25 k steps later in this step's body frame, the final one repeated
    last = np.flatnonzero(np.r_[new_ep, True])[0]  # last row of episode 0
    for i in (0, 10, last - 30, last):
        j = min(i + 25 * 3, last)
        d = data["pose"][j, :2] - data["pose"][i, :2]
        c, s_ = np.cos(data["pose"][i, 2]), np.sin(data["pose"][i, 2])
        np.testing.assert_allclose(data["waypoints"][i, 2], [c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1]], atol=1e-5)
    assert m["episodes"] == len(np.unique(ep))


def test_action_noise_perturbs_execution_not_labels(small_ds, tmp_path):
    """DART-style data: the env runs the noisy command (it enters the history), labels stay the
    expert's clean command; the same seed gives the same dataset."""
    clean = datasets.load_dataset(small_ds[0])
    np.testing.assert_array_equal(clean["executed"], clean["action"])
    runs = [datasets.generate_expert_dataset(400, tmp_path / f"n{i}", batch=4, segment=250,
                                             action_noise=(0.3, 0.0, 0.5)) for i in range(2)]
    a, b = (datasets.load_dataset(tmp_path / f"n{i}") for i in range(2))
    np.testing.assert_array_equal(a["executed"], b["executed"])
    assert runs[0]["action_noise"] == [0.3, 0.0, 0.5]
    moved = np.abs(a["executed"] - a["action"]).max(axis=0)
    assert moved[0] > 0.05 and moved[2] > 0.05 and moved[1] == 0.0
    same = np.diff(a["episode"]) == 0  # the next row's newest history entry is the executed command
    np.testing.assert_allclose(a["obs"][1:][same, 66:69], a["executed"][:-1][same], atol=1e-6)
    # the label is what the expert would command in that (perturbed) state: finite and in range
    assert np.all(a["action"][:, 0] >= 0) and np.all(a["action"][:, 1] == 0.0)
    with pytest.raises(DatasetError, match="action_noise"):
        datasets.generate_expert_dataset(10, tmp_path / "bad", action_noise=(0.1, -1.0, 0.0))


def test_dataset_wrong_hash_and_truncation(small_ds, tmp_path):
    import shutil
    d, m = small_ds
    bad = tmp_path / "bad"
    shutil.copytree(d, bad)
    f = bad / m["chunks"][1]["file"]
    raw = bytearray(f.read_bytes()); raw[-100] ^= 0xFF; f.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="sha256"):
        datasets.load_dataset(bad)
    f.write_bytes(bytes(raw[: len(raw) // 2]))
    with pytest.raises(DatasetError, match="truncated"):
        datasets.load_dataset(bad)
    with pytest.raises(DatasetError, match="manifest"):
        datasets.load_dataset(tmp_path / "nothing")
    with pytest.raises(EpisodesError):
        datasets.generate_expert_dataset(0, tmp_path / "x")


def test_render_png(tmp_path):
    from navlab.sim.render import render_episode
    es = evaluation.evaluation_set()
    ep = es["episodes"]
    p = np.stack([np.asarray(ep.start[0]), np.asarray(ep.goal[0])])
    out = render_episode(np.asarray(ep.forest.trees[0]), p[0], p[1], p, lidar_step=0, yaws=[0.0, 0.0],
                         out=tmp_path / "e.png")
    assert open(out, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_compacting_sweep_matches_one_program():
    """The sweep moves live episodes into smaller batches as others end; every episode's outcome,
    length and path must be what one batched program over all of them gives."""
    import jax

    from navlab.sim.nets import GOAL_SLICE

    def steer(p, obs):  # straight ahead: most episodes collide early, a few run to the step limit
        return jnp.stack([p[0], 0.0, p[1] * obs[GOAL_SLICE][1]])

    es = evaluation.evaluation_set(evaluation.validate(evaluation.EvalConfig(episodes=8)))
    env = evaluation.make_env(es["config"])
    act = lambda p, s, c: (steer(p, s.obs), c)
    params = jnp.array([1.5, 0.0])
    one = jax.jit(lambda p, e: evaluation.rollout(env, e, lambda s, c: act(p, s, c), max_steps=400))(
        params, es["episodes"])
    compact = evaluation.run_episodes(env, es["episodes"], act, params, max_steps=400)
    assert evaluation._batch_ladder(48) == [48, 16]
    ends = np.asarray(one.t)
    assert (ends < 400).sum() >= 32 and (ends == 400).any()  # the second batch size is really used
    for field in ("outcome", "t", "path_length", "done"):
        np.testing.assert_array_equal(np.asarray(getattr(compact, field)), np.asarray(getattr(one, field)), field)


def test_evaluation_set_cache_round_trip(tmp_path, monkeypatch):
    """A job process reuses the set another built (same arrays, same hash); a damaged file is rebuilt."""
    ec = evaluation.validate(evaluation.EvalConfig(episodes=2, densities=(0.04, 0.16)))
    monkeypatch.setenv(evaluation.SWEEP_CACHE_ENV, str(tmp_path))
    built = evaluation.evaluation_set.__wrapped__(ec)
    (cached,) = tmp_path.glob("evaluation-set-*.npz")
    again = evaluation.evaluation_set.__wrapped__(ec)
    assert again["hash"] == built["hash"] and again["rejected"] == built["rejected"]
    np.testing.assert_array_equal(np.asarray(again["episodes"].forest.trees), np.asarray(built["episodes"].forest.trees))
    np.testing.assert_array_equal(again["expert_length"], built["expert_length"])
    with np.load(cached) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["goal"] = arrays["goal"] + 1.0  # altered episodes no longer match the digest written with them
    np.savez(cached, **arrays)
    rebuilt = evaluation.evaluation_set.__wrapped__(ec)
    assert rebuilt["hash"] == built["hash"]

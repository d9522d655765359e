"""The joystick task, the locomotion PPO trainer (tiny, CPU) and the tracking report."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from navlab.sim.bodies import go1_weights as wlib
from navlab.sim.locomotion.joystick import CRITIC_DIM, METRIC_KEYS, JoystickEnv, default_joystick_config, sample_command


def test_command_sampling_covers_zero_yaw_and_the_box():
    cfg = default_joystick_config()
    cmds = np.asarray(jax.vmap(lambda k: sample_command(k, cfg))(jax.random.split(jax.random.PRNGKey(0), 4000)))
    zero = np.all(cmds == 0, axis=1)
    yaw_only = (cmds[:, 0] == 0) & (cmds[:, 1] == 0) & (cmds[:, 2] != 0)
    assert 0.07 < zero.mean() < 0.13 and 0.07 < yaw_only.mean() < 0.13
    assert cmds[:, 0].min() >= 0 and cmds[:, 0].max() <= 1.5 and cmds[:, 0].max() > 1.4
    assert np.abs(cmds[:, 1]).max() <= 0.6 and np.abs(cmds[:, 2]).max() <= 1.2


@pytest.mark.slow
def test_joystick_env_steps_finite_with_named_reward_terms():
    env = JoystickEnv()

    @jax.jit
    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, 2))
        return jax.lax.fori_loop(0, 3, lambda i, s: jax.vmap(env.step)(s, jnp.zeros((2, 12))), s)

    s = run(jax.random.PRNGKey(0))
    assert s.obs.shape == (2, 48) and s.critic_obs.shape == (2, CRITIC_DIM)
    assert set(s.metrics) == set(METRIC_KEYS)
    assert bool(jnp.all(jnp.isfinite(s.obs))) and bool(jnp.all(s.reward >= 0))
    assert not bool(jnp.any(s.done))
    assert float(jnp.min(s.metrics["reward/pose"])) > 0.5  # near the standing pose


@pytest.mark.slow
def test_tiny_ppo_run_writes_a_loadable_policy_with_its_record(tmp_path):
    from navlab.sim.locomotion.train import default_loco_config, train

    cfg = default_loco_config().replace(num_envs=8, unroll_length=8, num_minibatches=2, update_epochs=2,
                                        policy_hidden=(16, 16), value_hidden=(16, 16), iterations_per_chunk=2)
    seen = []
    train(steps=8 * 8 * 2 * 3, out=tmp_path, config=cfg, eval_envs=4, eval_steps=60, save_every=1,
                progress=seen.append)
    assert [p["steps"] for p in seen] == [128, 256, 384]
    assert all(np.isfinite(p["reward"]) and p["steps_per_s"] > 0 for p in seen)
    pol = wlib.load_policy(tmp_path / wlib.POLICY_FILE)
    assert pol.record["trained"] is True and pol.record["final"] is True and pol.record["steps"] == 384
    shipped = wlib.load_policy().record  # training again yields a record of the same fields as the shipped one
    assert set(pol.record) == set(shipped) and set(pol.record["config"]) == set(shipped["config"])
    assert set(pol.record["final_tracking"]) == set(shipped["final_tracking"]) == {
        "n_envs", "err_vx", "err_vy", "err_vyaw", "fall_rate"}
    assert [l["w"].shape for l in pol.layers] == [(48, 16), (16, 16), (16, 12)]
    assert np.all(pol.obs_std > 0)


@pytest.mark.slow
def test_tracking_report_writes_table_plot_and_json(tmp_path):
    from navlab.sim.locomotion.report import REGIONS, write_report

    path = tmp_path / "p.npz"
    wlib.save_policy(path, wlib.untrained_policy(hidden=(16,)))
    res = write_report(path, tmp_path / "rep", n_envs=24, n_steps=60)
    md = (tmp_path / "rep" / "tracking.md").read_text()
    assert all(r in md for r in REGIONS) and "trained=False" in md
    assert (tmp_path / "rep" / "tracking.png").stat().st_size > 1000
    assert sum(r["n_envs"] for r in res["regions"].values()) == 24
    standing = res["regions"]["standing"]
    if standing["n_envs"]:  # the untrained actor outputs ≈ 0: it stands, so standing errors are small
        assert standing["err_vx"] < 0.1 and standing["fall_rate"] == 0.0


@pytest.mark.slow
def test_tracking_measures_an_action_fn_as_it_measures_a_policy_file():
    """Another trainer's deterministic policy (benchmarks/peers: Brax's) is measured by the same rollout."""
    from functools import partial

    from navlab.sim.locomotion.report import evaluate_tracking

    pol = wlib.untrained_policy(hidden=(16,))
    by_file = evaluate_tracking(pol, n_envs=4, n_steps=55)
    by_fn = evaluate_tracking(partial(wlib.policy_action, pol.as_jax()), n_envs=4, n_steps=55)
    assert by_fn["overall"] == by_file["overall"] and by_fn["overall"]["n_envs"] == 4


@pytest.mark.slow
def test_time_limit_stops_early_and_still_leaves_a_recorded_policy(tmp_path):
    from navlab.sim.locomotion.train import default_loco_config, train

    cfg = default_loco_config().replace(num_envs=4, unroll_length=4, num_minibatches=2, update_epochs=1,
                                        policy_hidden=(8,), value_hidden=(8,), iterations_per_chunk=1)
    rec = train(steps=16 * 100, out=tmp_path, config=cfg, time_limit_s=1.0, eval_envs=2, eval_steps=55,
                progress=None)
    pol = wlib.load_policy(tmp_path / wlib.POLICY_FILE)
    assert rec["steps"] == 16 and pol.record["steps"] == 16 and pol.record["steps_requested"] == 1600
    assert pol.record["final"] is True and pol.record["stopped_early"] is True and "final_tracking" in pol.record


def test_cli_passes_options_to_the_locomotion_entry_points():
    """`nodrift navlab train-locomotion --help` shows the trainer's own options; a bad option of
    another command is still refused."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]
    run = lambda *a: subprocess.run([sys.executable, "-m", "servers.cli", *a], capture_output=True, text=True,
                                    cwd=root, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}, timeout=120)
    out = run("navlab", "train-locomotion", "--help")
    assert out.returncode == 0 and "--time-limit-s" in out.stdout and "--envs" in out.stdout
    bad = run("roles", "--bogus")
    assert bad.returncode == 2 and "unrecognized arguments: --bogus" in bad.stderr

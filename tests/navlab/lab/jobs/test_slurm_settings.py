"""The SLURM backend's settings and batch scripts, without a cluster: what a lab's navlab.toml asks
for reaches the sbatch script, and misconfiguration is said clearly."""

from __future__ import annotations

from pathlib import Path

import pytest

from navlab.lab.jobs import slurm


def write_config(lab: Path, text: str) -> Path:
    (lab / slurm.LAB_CONFIG).write_text(text)
    return lab


def test_local_is_the_default_and_the_command_line_wins(tmp_path):
    assert slurm.backend_of(tmp_path) == "local"
    write_config(tmp_path, '[jobs]\nbackend = "slurm"\n')
    assert slurm.backend_of(tmp_path) == "slurm" and slurm.backend_of(tmp_path, "local") == "local"
    with pytest.raises(slurm.SlurmError, match="unknown job backend 'pbs'.*local, slurm"):
        slurm.backend_of(tmp_path, "pbs")


def test_unknown_keys_and_bad_toml_are_named(tmp_path):
    write_config(tmp_path, "[jobs.slurm]\npartion = 'gpu'\n")
    with pytest.raises(slurm.SlurmError, match="unknown keys partion; known keys: .*partition"):
        slurm.load_settings(tmp_path)
    write_config(tmp_path, "[jobs\n")
    with pytest.raises(slurm.SlurmError, match="not valid TOML"):
        slurm.backend_of(tmp_path)


def test_the_script_asks_for_the_kinds_resources_and_time_at_its_scale(tmp_path):
    write_config(tmp_path, '[jobs.slurm]\npartition = "gpu"\naccount = "nav"\ngpus = 1\ncpus = 8\nmem = "32G"\n'
                           'extra = ["--constraint=h100"]\nsetup = ["module load cuda"]\n'
                           '[jobs.slurm.kinds.evaluate]\ngpus = 0\ncpus = 2\n[jobs.slurm.minutes]\ntrain = {tiny = 7}\n')
    s = slurm.load_settings(tmp_path)
    run = tmp_path / "runs" / "job-1"
    script = slurm.batch_script(s, name="navlab-train-c1", kind="train", scale="tiny", run_dirs=[run],
                                commands=[["python", "-m", "navlab.lab.jobs.slurm_worker", "--task", "LAB", "job-1"]])
    for line in ("--partition=gpu", "--account=nav", "--gpus=1", "--cpus-per-task=8", "--mem=32G",
                 "--time=0:07:00", "--constraint=h100", f"--output={run / 'log.txt'}", "--open-mode=append",
                 f"--chdir={run}", "--no-requeue"):
        assert f"#SBATCH {line}" in script, line
    assert "module load cuda" in script and script.rstrip().endswith("--task LAB job-1")
    evaluate = slurm.batch_script(s, name="e", kind="evaluate", scale="paper", run_dirs=[run], commands=[["x"]])
    assert "--gpus" not in evaluate and "--cpus-per-task=2" in evaluate and "--time=4:00:00" in evaluate
    jailed = slurm.batch_script(s, name="e", kind="evaluate", scale="paper", run_dirs=[run], commands=[["x"]],
                                limit_s=90)  # a jailed job's wall clock caps the time limit
    assert "#SBATCH --time=0:02:00" in jailed
    # a train job of three seeds trains them as one program: up to three times one seed's time
    together = slurm.batch_script(s, name="t", kind="train", scale="tiny", run_dirs=[run], commands=[["x"]], seeds=3)
    assert "#SBATCH --time=0:21:00" in together


def test_a_cards_seeds_are_one_array_each_task_its_own_job_and_log(tmp_path):
    runs = [tmp_path / f"job-{i}" for i in range(3)]
    script = slurm.batch_script(slurm.SlurmSettings(), name="n", kind="train", scale="small", run_dirs=runs,
                                commands=[["run", f"job-{i}"] for i in range(3)])
    assert "#SBATCH --array=0-2" in script and "--time=2:00:00" in script
    assert all(f"  {i}) exec run job-{i} ;;" in script for i in range(3))
    assert 'exec >>"$run_dir/log.txt"' in script and str(runs[2]) in script


def test_scale_is_read_from_the_dataset_size():
    assert slurm.scale_of({"config": {"dataset": {"transitions": 10_000}}}) == "tiny"
    assert slurm.scale_of({"transitions": 60_000}) == "small"
    assert slurm.scale_of({"config": {"dataset": {"transitions": 8_650_000}}}) == "paper"


def test_slurm_states_map_onto_navlabs():
    assert slurm.navlab_state("PENDING") == "queued" and slurm.navlab_state("REQUEUED") == "queued"
    assert slurm.navlab_state("RUNNING") == "running" and slurm.navlab_state("COMPLETING") == "running"
    assert slurm.navlab_state("CANCELLED by 0") == "ended" and slurm.navlab_state("NODE_FAIL") == "ended"
    assert "NODE_FAIL" in slurm.REQUEUE_ONCE and "PREEMPTED" in slurm.REQUEUE_ONCE


def test_no_sbatch_on_path_is_said_at_start_up(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(slurm.SlurmError, match="sbatch is not on PATH.*--backend local"):
        slurm.Scheduler(slurm.SlurmSettings()).check()

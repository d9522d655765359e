"""The anchor-table driver (benchmarks/anchor_table.py) end to end at tiny scale on the CPU: an offline
paradigm (PIL control: datagen, the seeds in one program, both evaluation sets, the one-seed baseline),
the strafe-and-brake design (its plugin's regenerated data) and an online one (PPO, stopped by its
budget), then the ablation projection from their records."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from benchmarks import anchor_table  # noqa: E402
from navlab.sim.datasets import load_dataset  # noqa: E402

SMOKE = ["--scale", "tiny", "--seeds", "2", "--episodes", "2", "--heldout-episodes", "3"]


def _check(record: dict, paradigm: str) -> None:
    assert record["paradigm"] == paradigm and record["seeds"] == [0, 1]
    assert record["machine"]["platform"] == "cpu" and record["machine"]["device"]
    for which, episodes in (("pinned", 2), ("heldout", 3)):
        s = record[which]
        assert s["episodes_per_density"] == episodes and len(s["per_seed"]) == 2
        assert 0.0 <= s["mean"] <= 100.0 and s["sd"] is not None and len(s["success"]) == 6
        lo, hi = s["bootstrap_ci"]
        assert lo <= s["mean"] <= hi
    # the held-out set is another set of forests, the pinned one the cards' sweep
    one = record["per_seed"][0]
    assert one["pinned"]["forests_hash"] != one["heldout"]["forests_hash"]
    assert record["paper"] == anchor_table.PAPER[paradigm]
    t = record["timing"]
    assert t["fit_s"] > 0 and t["compile_s"] is not None and record["evaluate_s"] > 0


@pytest.mark.slow
def test_driver_offline_and_online_then_projection(tmp_path, capsys):
    out, data = tmp_path / "out", tmp_path / "data"
    args = [*SMOKE, "--out", str(out), "--data", str(data)]
    assert anchor_table.main(["pil-control", *args, "--baseline", "--transitions", "2000", "--steps", "200",
                              "--filter", "collision-cone"]) == 0
    bc = json.loads((out / "anchor_pil-control_tiny_cpu.json").read_text())
    _check(bc, "pil-control")
    # the same trained seeds, frozen under the filter, on both sets: a row of its own in the table
    f = bc["filtered"]
    assert f["filter"] == "collision-cone" and f["paper"] is None  # the paper reports the cone on DAgger only
    for which, episodes in (("pinned", 2), ("heldout", 3)):
        assert f[which]["episodes_per_density"] == episodes and len(f[which]["per_seed"]) == 2
    assert "| pil-control + collision-cone (frozen) | 2 |" in capsys.readouterr().out
    assert bc["dataset"]["action_noise"] == [0.3, 0.0, 0.5] and not bc["datagen_reused"]
    assert [r["steps"] for r in bc["runs"]] == [200, 200]
    # the baseline trained seed 0 alone and stopped where seed 0 of the program did
    assert bc["baseline"]["same_as_seed0"] and bc["baseline"]["wall_ratio"] > 0

    # the paper's strafe-and-brake design: the example plugin loaded as a card's, the demonstrations
    # regenerated through it (lateral-velocity labels where the plain expert's are all zero)
    assert anchor_table.main(["pil-control-strafe-brake", *args, "--transitions", "2000", "--steps", "200"]) == 0
    sb = json.loads((out / "anchor_pil-control-strafe-brake_tiny_cpu.json").read_text())
    _check(sb, "pil-control-strafe-brake")
    assert sb["dataset"]["expert_layers"] == [{"name": "strafe-brake", "params": {"within": 1.0}}]
    assert not sb["datagen_reused"] and sb["dataset"]["name"] != bc["dataset"]["name"]
    vy = {r["dataset"]["name"]: load_dataset(data / r["dataset"]["name"])["action"][:, 1] for r in (bc, sb)}
    assert not vy[bc["dataset"]["name"]].any() and vy[sb["dataset"]["name"]].any()

    # PPO: 8 envs × 25 steps per iteration; a zero budget cancels both seeds after their first chunk
    assert anchor_table.main(["ppo", *args, "--envs", "8", "--steps", "4000", "--budget-s", "0"]) == 0
    ppo = json.loads((out / "anchor_ppo_tiny_cpu.json").read_text())
    _check(ppo, "ppo")
    assert ppo["timing"]["budget_stopped"] and {r["stop_reason"] for r in ppo["runs"]} == {"cancelled"}
    assert ppo["env_steps_per_seed"] == [10 * 200, 10 * 200]  # one chunk of 10 iterations each
    table = capsys.readouterr().out
    assert "| ppo | 2 |" in table and "stopped by --budget-s" in table

    proj = anchor_table.projection(out, 79, scale="tiny")
    assert set(proj["per_paradigm"]) == {"pil-control", "ppo"}  # a design row is no experiment of the ablation
    # PPO's training is extrapolated from the chunk it ran to its planned steps
    assert proj["per_paradigm"]["ppo"]["train"] == pytest.approx(2 * ppo["timing"]["train_s"])
    assert proj["even_mix_gpu_hours"] > 0


def test_unknown_filter_is_refused_with_the_built_in_names(capsys):
    with pytest.raises(SystemExit) as exc:
        anchor_table.main(["dagger", "--filter", "cone"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--filter 'cone'" in err and "collision-cone" in err


def test_a_go1_row_is_its_own_file_and_no_experiment_of_the_projection(tmp_path):
    exp = anchor_table.experiment("ppo", "tiny", body="go1")
    assert exp.body == "go1" and anchor_table.experiment("ppo", "tiny").body == "kinematic"
    assert anchor_table.result_path(tmp_path, "ppo", "paper", "gpu", "go1").name == "anchor_ppo_go1_gpu.json"
    assert anchor_table.result_path(tmp_path, "ppo", "tiny", "cpu").name == "anchor_ppo_tiny_cpu.json"
    # the projection prices the ablation on the kinematic body: a go1 record alone leaves nothing to price
    (tmp_path / "anchor_ppo_go1_tiny_cpu.json").write_text(json.dumps({"paradigm": "ppo", "body": "go1", "scale": "tiny"}))
    with pytest.raises(SystemExit, match="no tiny-scale anchor"):
        anchor_table.projection(tmp_path, 79, scale="tiny")

"""Design proof (issue 14, item 2): the paper's evasive strafe-and-brake layer on the expert.

The design card (pil-control@tiny + `dataset.expert_layers = [strafe-brake]`, the shipped example)
and its matched control (the same card without the layer) are built, reviewed, launched and run
through MCP by the roles, a real worker running the jobs. The design regenerates its own
demonstrations in a jailed data job: their lateral-velocity labels are no longer all zero, while the
control's (the anchor's DART noise leaves vy alone) are exactly zero; both cards are evaluated.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navlab.lab.jobs import JobQueue
from navlab.sim.datasets import load_dataset
from tests.navlab.proofs.support import Design, build_and_run, example

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

STEPS = 60
LAYER = [{"name": "strafe-brake", "params": {"within": 1.0}}]


def designs() -> tuple[Design, Design]:
    design = Design("pil-control-b1", "pil-control", "anchor:pil-control@tiny", "strafe-and-brake expert layer",
                    plugins={"strafe_brake.py": example("strafe_brake.py")},
                    changes={"dataset.expert_layers": LAYER, "trainer.steps": STEPS})
    control = Design("pil-control-b2", "pil-control", "anchor:pil-control@tiny", "matched control (no layer)",
                     changes={"trainer.steps": STEPS})
    return design, control


def data_job(lab: Path, out) -> dict:
    [job] = [j for j in out.jobs if j["kind"] == "generate-data"]
    return JobQueue(lab).get(job["id"])


async def test_strafe_brake_demonstrations_move_sideways_and_both_cards_evaluate(tmp_path):
    lab = tmp_path / "lab"
    design, control = designs()
    outcomes = [await build_and_run(lab, d, episodes=1) for d in (design, control)]
    for out in outcomes:
        assert all(j["state"] == "succeeded" for j in out.jobs), out.jobs
        [seed] = [s for s in out.card.results.seeds if s.seed == 0]
        evaluate = next(j for j in out.jobs if j["kind"] == "evaluate")
        assert seed.provenance.job_id == evaluate["id"] and seed.provenance.eval_config_hash
        assert out.composite is not None
    ours, theirs = (data_job(lab, out) for out in outcomes)
    ours_dir, theirs_dir = Path(ours.result["dataset_dir"]), Path(theirs.result["dataset_dir"])
    assert ours_dir != theirs_dir
    # the design's plugins ran, so its data job was jailed and wrote in its own run directory
    assert ours.spec["workspace"] and ours_dir.is_relative_to(lab / "runs" / ours.id)
    assert "workspace" not in theirs.spec and theirs_dir.is_relative_to(lab / "datasets")
    manifest = json.loads((ours_dir / "manifest.json").read_text())
    assert manifest["expert_layers"] == [{"name": "strafe-brake", "params": {"within": 1.0}}]
    vy_design, vy_control = load_dataset(ours_dir)["action"][:, 1], load_dataset(theirs_dir)["action"][:, 1]
    assert np.count_nonzero(vy_design) > 0 and np.all(np.abs(vy_design) <= 0.6)
    assert np.all(vy_control == 0.0)

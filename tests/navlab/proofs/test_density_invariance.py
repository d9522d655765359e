"""Proof of the density-invariance auxiliary head (the paper's Hybrid II A/B) at tiny scale.

DAgger with the shipped `density-invariance` auxiliary loss against its matched control (the same
anchor, no auxiliary), each built through MCP by the roles and run by a real worker (the design's jobs
jailed: it has a plugin). The design's student logs aux/density-invariance every round; its policy
checkpoint holds only the policy network (no auxiliary params), so the evaluation, which loads no
plugins, runs it as today; and the auxiliary really changed the network it trained.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navlab.lab.workspace import ExperimentConfig
from tests.navlab.proofs.support import Design, build_and_run, example

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

AUX = {"name": "density-invariance", "weight": 0.5, "params": {"thin": 0.25, "phantoms": 2}}
TINY = {"trainer.steps": 60, "trainer.steps_per_chunk": 20, "dataset.transitions": 3200}  # the envelope allows ÷3.2; the cards share one data job


def design() -> Design:
    return Design("dagger-b1", "dagger", "anchor:dagger@tiny", "density-invariance auxiliary head",
                  plugins={"density_invariance_aux.py": example("density_invariance_aux.py")},
                  changes={"network.auxiliary": [AUX], **TINY},
                  prediction="Composite rises over the matched control: the core ignores density.")


def control() -> Design:
    return Design("dagger-b2", "dagger", "anchor:dagger@tiny", "matched control (no auxiliary)", changes=dict(TINY))


def train_job(outcome, lab):
    from navlab.lab.jobs import JobQueue

    [job] = [JobQueue(lab).get(j["id"]) for j in outcome.jobs if j["kind"] == "train"]
    return job


async def test_density_invariance_aux_trains_beside_dagger_and_leaves_the_policy_checkpoint_plain(tmp_path):
    from navlab.lab.trainers import load_policy
    from navlab.sim import auxiliary
    from navlab.sim.checkpoints import read_checkpoint_meta

    lab = tmp_path / "lab"
    ours, theirs = await build_and_run(lab, design(), episodes=1), await build_and_run(lab, control(), episodes=1)
    for out in (ours, theirs):
        assert all(j["state"] == "succeeded" for j in out.jobs), out.jobs
        [seed0] = [s for s in out.card.results.seeds if s.seed == 0]
        assert out.composite is not None and seed0.provenance.job_id and seed0.provenance.checkpoint_hash
    design_train, control_train = train_job(ours, lab), train_job(theirs, lab)
    for out, job in ((ours, design_train), (theirs, control_train)):  # each result is its own checkpoint's
        [seed0] = [s for s in out.card.results.seeds if s.seed == 0]
        assert seed0.provenance.checkpoint_hash == job.result["checkpoint_hash"]
    # the auxiliary loss is logged for the initial student and every round, finite; the control has none
    rounds = design_train.result["rounds"]
    assert len(rounds) == 2 and all(math.isfinite(r["aux/density-invariance"]) for r in rounds), rounds
    assert not any(k.startswith("aux/") for r in control_train.result["rounds"] for k in r)
    # the checkpoints hold the same arrays (the policy network and normaliser, nothing auxiliary) ...
    ckpt = design_train.result["checkpoint"]
    paths = read_checkpoint_meta(ckpt)["paths"]
    assert paths == read_checkpoint_meta(control_train.result["checkpoint"])["paths"]
    assert not any("aux" in p for p in paths)
    # ... and this process, with no plugin registered, loads the design's policy and runs it
    assert "density-invariance" not in auxiliary.PLUGIN_AUXILIARY
    exp = ExperimentConfig.model_validate(design_train.spec["config"])
    assert [a.name for a in exp.network.auxiliary] == ["density-invariance"]
    policy, params, digest = load_policy(exp, ckpt)
    assert digest == design_train.result["checkpoint_hash"]
    assert np.all(np.isfinite(np.asarray(policy(params, np.full((2, 75), 0.5, np.float32)))))
    # the auxiliary changed what was trained: same data, seed and schedule, another network
    assert design_train.result["checkpoint_hash"] != control_train.result["checkpoint_hash"]

"""Proof: the paper's lateral nudge head after the trajectory tracker, against its matched control.

Both cards start from ``anchor:pil-trajectory@tiny`` with the same Pure Pursuit lookahead (the
``controller`` table); the design adds ``network.tracker_head = "lateral-nudge"`` (the shipped example
navlab/lab/examples/plugins/lateral_nudge.py). Each is built, reviewed, launched and run through MCP
and a real worker (tests/navlab/proofs/support.py). The design's checkpoint must carry the head, and
its policy must emit a lateral velocity where the control's (Pure Pursuit's) is exactly zero.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from navlab.lab import components, trainers
from navlab.lab.workspace import CONFIG, load_config_text
from navlab.sim import nets
from navlab.sim.checkpoints import read_checkpoint_meta
from navlab.sim.datasets import load_dataset
from tests.navlab.proofs.support import Design, build_and_run, example

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

LOOKAHEAD = {"controller.lookahead_index": 5, "trainer.steps": 60}  # the same tracker on both cards
CONTROL = Design("pil-trajectory-b1", "pil-trajectory", "anchor:pil-trajectory@tiny",
                 "matched control: Pure Pursuit at lookahead 5, no head", changes=dict(LOOKAHEAD))
NUDGE = Design("pil-trajectory-b2", "pil-trajectory", "anchor:pil-trajectory@tiny",
               "lateral nudge head after the tracker", plugins={"lateral_nudge.py": example("lateral_nudge.py")},
               changes={**LOOKAHEAD, "network.tracker_head": "lateral-nudge"},
               prediction="A learned lateral nudge after the tracker raises the composite over the matched control.")
# Evaluation of a plugin policy (jax.export in a child process) lands with another part of issue 14; until
# then the nudge card's evaluate job fails ("unknown tracker head") and its evaluation assertions are skipped.
PLUGIN_EVALUATION = importlib.util.find_spec("navlab.lab.policy_export") is not None


def by_kind(outcome, kind: str) -> dict:
    [job] = [j for j in outcome.jobs if j["kind"] == kind]
    return job


def loaded_policy(lab: Path, design: Design, checkpoint: str):
    """The trained policy, loaded in this (test) process with the card's plugins, as an evaluation would."""
    workspace = lab / "workspaces" / design.card_id
    before = dict(components._REGISTRY)
    try:
        components.load_plugins(workspace, design.card_id)
        exp = load_config_text((workspace / CONFIG).read_text(), design.card_id)
        policy, params, digest = trainers.load_policy(exp, checkpoint)
        return exp, policy, params, digest
    finally:
        components._REGISTRY.clear()
        components._REGISTRY.update(before)


async def test_the_nudge_head_trains_after_the_tracker_and_adds_vy_where_the_control_has_none(tmp_path):
    from navlab.lab.jobs import JobQueue

    lab = tmp_path / "lab"
    control = await build_and_run(lab, CONTROL, episodes=1)
    nudge = await build_and_run(lab, NUDGE, episodes=1)
    queue = JobQueue(lab)
    try:
        # every job of the control succeeded; the nudge card's data and train jobs did
        assert all(j["state"] == "succeeded" for j in control.jobs), control.jobs
        for kind in ("generate-data", "train"):
            assert by_kind(nudge, kind)["state"] == "succeeded", nudge.jobs
        trained = {d.card_id: queue.get(by_kind(o, "train")["id"]).result for d, o in ((CONTROL, control),
                                                                                      (NUDGE, nudge))}
        # the checkpoint holds the head's params (under net["tracker"]); the control's has none
        paths = read_checkpoint_meta(trained[NUDGE.card_id]["checkpoint"])["paths"]
        assert any("['tracker']" in p for p in paths), paths
        assert not any("['tracker']" in p for p in read_checkpoint_meta(trained[CONTROL.card_id]["checkpoint"])["paths"])

        exp_c, policy_c, params_c, _ = loaded_policy(lab, CONTROL, trained[CONTROL.card_id]["checkpoint"])
        exp_n, policy_n, params_n, digest = loaded_policy(lab, NUDGE, trained[NUDGE.card_id]["checkpoint"])
        assert exp_n.network.tracker_head == "lateral-nudge" and exp_n.controller == exp_c.controller
        assert exp_n.controller["lookahead_index"] == 5
        obs = jnp.asarray(load_dataset(queue.get(by_kind(nudge, "generate-data")["id"]).result["dataset_dir"])
                          ["obs"][:512])
        vy_c = np.asarray(policy_c(params_c, obs))[:, 1]
        vy_n = np.asarray(policy_n(params_n, obs))[:, 1]
        assert np.all(vy_c == 0.0)                                  # Pure Pursuit's vy is hard-coded to zero
        assert np.any(vy_n != 0.0) and np.all(np.abs(vy_n) <= nets.CMD_HIGH[1])  # the nudge, in the box

        # both cards have seed-0 results with the design's provenance (the control's today; the nudge
        # card's once evaluation loads plugin policies)
        assert control.composite is not None
        [seed] = [s for s in control.card.results.seeds if s.seed == 0]
        assert seed.provenance.checkpoint_hash == trained[CONTROL.card_id]["checkpoint_hash"]
        if not PLUGIN_EVALUATION:
            assert by_kind(nudge, "evaluate")["state"] == "failed"
            # meanwhile the pinned sweep runs the nudge policy in this process (its plugins loaded), as the
            # control's evaluate job ran its policy: same evaluation hash
            from navlab.sim.evaluation import evaluate

            swept = evaluate(policy_n, params_n, episodes=1, body=exp_n.body)
            assert 0.0 <= swept.composite <= 100.0 and swept.eval_hash == seed.provenance.eval_config_hash
            pytest.xfail("the evaluate job of a plugin-head card needs the plugin-policy evaluation "
                         "(navlab.lab.policy_export, another part of issue 14); train and checkpoint are proven")
        # --- these run once evaluation loads plugin policies (merge of the evaluation part) ---
        assert all(j["state"] == "succeeded" for j in nudge.jobs), nudge.jobs
        assert nudge.composite is not None
        [seed] = [s for s in nudge.card.results.seeds if s.seed == 0]
        assert seed.provenance.checkpoint_hash == trained[NUDGE.card_id]["checkpoint_hash"] == digest
        assert seed.provenance.eval_config_hash == [s for s in control.card.results.seeds
                                                    if s.seed == 0][0].provenance.eval_config_hash
    finally:
        nets.PLUGIN_TRACKER_HEADS.clear()

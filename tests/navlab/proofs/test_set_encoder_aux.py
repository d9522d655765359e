"""Proof: the paper's permutation-invariant set-encoder auxiliary for privileged PPO, built through the
MCP tools (builder writes examples/plugins/set_encoder_aux.py and lists it in `network.auxiliary`),
reviewed, launched and run by a real (jailed) worker, beside its matched control. The design's learner
state holds the set encoder and its probe from the actor's core (the control's holds none); the policy
checkpoint, which the evaluation loaded with no plugin present, is the control's shape."""

from __future__ import annotations

import pytest

from tests.navlab.proofs.ppo_design import TINY_STEPS, leaf_shapes, run_pair
from tests.navlab.proofs.support import Design, example

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

DESIGN = Design("ppo-privileged-b1", "ppo-privileged", "anchor:ppo-privileged@tiny",
                "permutation-invariant set-encoder auxiliary",
                plugins={"set_encoder_aux.py": example("set_encoder_aux.py")},
                changes={"network.auxiliary": [{"name": "set-encoder", "weight": 0.1, "params": {"width": 32}}],
                         **TINY_STEPS},
                prediction="A core that agrees with an order-free obstacle summary generalises across densities; "
                           "composite rises over the matched control.")
AUX = "['state'].learner.params['aux']['set-encoder']"


async def test_set_encoder_aux_design_and_its_matched_control(tmp_path):
    lab = tmp_path / "lab"
    design, matched = await run_pair(lab, DESIGN)
    state, plain = leaf_shapes(lab, design), leaf_shapes(lab, matched)
    # the design ran: the set encoder (width 32, from the card's params) and the probe from the core (128)
    assert state[f"{AUX}['phi1']['w']"] == (3, 32) and state[f"{AUX}['probe']['w']"] == (128, 32)
    assert not any("['aux']" in p for p in plain)
    # trained with the policy, never saved with it: the evaluated checkpoints match leaf for leaf
    assert leaf_shapes(lab, design, name="policy.npz") == leaf_shapes(lab, matched, name="policy.npz")
    assert not any("aux" in p for p in leaf_shapes(lab, design, name="policy.npz"))

"""Proof: the paper's critic-only nearest-obstacle clearance descriptor for privileged PPO, built through
the MCP tools (builder writes examples/plugins/clearance_critic.py and lists it in `critic_features`),
reviewed, launched and run by a real (jailed) worker, beside its matched control. The design's critic
reads 3 more values (its learner state shows a 98-wide first value layer, the control's 95); the actor,
and so the policy checkpoint the evaluation loaded with no plugin present, is the control's shape."""

from __future__ import annotations

import pytest

from tests.navlab.proofs.ppo_design import TINY_STEPS, leaf_shapes, run_pair
from tests.navlab.proofs.support import Design, example

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

DESIGN = Design("ppo-privileged-b1", "ppo-privileged", "anchor:ppo-privileged@tiny",
                "critic-only nearest-obstacle clearance descriptor",
                plugins={"clearance_critic.py": example("clearance_critic.py")},
                changes={"critic_features": [{"name": "nearest-clearance", "params": {"scale_m": 2.0}}], **TINY_STEPS},
                prediction="The critic's clearance descriptor lowers value error near trees; composite rises over "
                           "the matched control.")


def first_value_layer(shapes: dict[str, tuple]) -> tuple:
    [shape] = [s for p, s in shapes.items() if p.startswith("['state'].learner.params['value']")
               and p.endswith("['mlp'][0]['w']")]
    return shape


async def test_clearance_critic_design_and_its_matched_control(tmp_path):
    lab = tmp_path / "lab"
    design, matched = await run_pair(lab, DESIGN)
    # the design ran: its critic read 75 observation + 20 waypoint + 3 clearance values; the control's 95
    assert first_value_layer(leaf_shapes(lab, design))[0] == 98
    assert first_value_layer(leaf_shapes(lab, matched))[0] == 95
    # the actor never saw them: the evaluated checkpoints have the same leaves and shapes
    assert leaf_shapes(lab, design, name="policy.npz") == leaf_shapes(lab, matched, name="policy.npz")

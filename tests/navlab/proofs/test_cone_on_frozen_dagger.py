"""Design proof: the built-in collision cone on a frozen DAgger checkpoint (an inference-time card).

A tiny DAgger card is trained and evaluated through the harness (the roles' MCP calls, a real worker);
then an inference-time card freezes its seed 0 under `collision-cone` and is built and run the same
way. The matched control is the frozen card's own result. The proof checks that every job succeeded,
that both cards hold seed-0 results, that the design's provenance names the frozen checkpoint by the
hash the control recorded, that the design trained nothing, and that the cone really changes what the
frozen policy emits (stopped inside the margin of an obstacle, unchanged in the open).
"""

from __future__ import annotations

import numpy as np
import pytest

from navlab.lab import trainers
from navlab.lab.jobs import JobQueue
from navlab.lab.workspace import ExperimentConfig
from tests.navlab.proofs.support import Design, build_and_run

pytestmark = [pytest.mark.anyio, pytest.mark.slow]

CONTROL = Design("dagger-b1", "dagger", "anchor:dagger@tiny", "tiny DAgger: the checkpoint to freeze")


def cone_design(scale: str = "tiny") -> Design:
    return Design("dagger-b2", "dagger", f"anchor:dagger@{scale}", "collision cone on the frozen DAgger seed 0",
                  changes={"frozen": {"card": CONTROL.card_id, "seed": 0}, "filters": [{"name": "collision-cone"}]},
                  prediction="The cone on the frozen checkpoint raises the composite over the checkpoint alone.")


def surrounded(range_m: float) -> np.ndarray:
    """An observation [75]: goal straight ahead at 10 m, every LiDAR return `range_m` away."""
    obs = np.zeros(75, np.float32)
    obs[0], obs[2:66] = 10.0 / (30 * np.sqrt(2)), range_m / 10.0
    return obs


async def test_collision_cone_on_a_frozen_dagger_checkpoint(tmp_path):
    lab = tmp_path / "lab"
    control = await build_and_run(lab, CONTROL, episodes=1)
    assert all(j["state"] == "succeeded" for j in control.jobs), control.jobs
    assert control.composite is not None
    design = await build_and_run(lab, cone_design(), episodes=1)
    assert all(j["state"] == "succeeded" for j in design.jobs), design.jobs
    assert [j["kind"] for j in design.jobs] == ["evaluate"]  # nothing trained: an inference-time card
    assert design.composite is not None and design.card.result_class == "inference-time"
    [mine] = [s for s in design.card.results.seeds if s.seed == 0]
    [theirs] = [s for s in control.card.results.seeds if s.seed == 0]
    frozen = mine.provenance.frozen_checkpoint
    assert (frozen.card_id, frozen.seed, frozen.checkpoint_hash) == (CONTROL.card_id, 0, theirs.provenance.checkpoint_hash)
    assert mine.provenance.checkpoint_hash == theirs.provenance.checkpoint_hash
    assert mine.provenance.policy_export_hash is None  # a built-in filter: the in-process path, unchanged

    # What the design changes: the frozen policy's command, slowed by the cone near an obstacle only.
    spec = JobQueue(lab).get(design.jobs[0]["id"]).spec
    exp = ExperimentConfig.model_validate(spec["config"])
    bare = exp.model_copy(update={"filters": []})
    filtered, params, _ = trainers.load_policy(exp, spec["frozen"]["checkpoint"])
    unfiltered, _, _ = trainers.load_policy(bare, spec["frozen"]["checkpoint"])
    # 0.35 m: inside robot radius + margin (0.4 m), so no speed can stop in time; 10 m: nothing to brake for
    near, open_ = surrounded(0.35), surrounded(10.0)
    speed = lambda policy, obs: float(np.linalg.norm(np.asarray(policy(params, obs))[:2]))  # noqa: E731
    assert speed(filtered, near) < 1e-6 < speed(unfiltered, near)
    np.testing.assert_allclose(filtered(params, open_), unfiltered(params, open_), rtol=1e-5, atol=1e-6)

"""What the two privileged-PPO proofs share: the tiny card pair (design vs matched control) and the
evidence a train job leaves in its learner state (state/last.npz: the critic's and auxiliaries' params,
which the policy checkpoint does not hold)."""

from __future__ import annotations

from pathlib import Path

from navlab.lab.jobs import JobQueue
from navlab.sim.checkpoints import read_checkpoint_meta
from tests.navlab.proofs.support import Design, Outcome, build_and_run

# ppo-privileged@tiny trains 50k env steps; the proofs take two iterations of its 32 envs × 25 steps
TINY_STEPS = {"trainer.total_steps": 2 * 32 * 25}


def control(card_id: str) -> Design:
    """The matched control: the same anchor and trainer budget, no plugin."""
    return Design(card_id, "ppo-privileged", "anchor:ppo-privileged@tiny", "matched control: privileged PPO",
                  changes=dict(TINY_STEPS))


def leaf_shapes(lab: Path, outcome, kind: str = "train", name: str = "state/last.npz") -> dict[str, tuple]:
    """{leaf path: shape} of a checkpoint the outcome's `kind` job wrote in its run folder."""
    [job] = [j for j in outcome.jobs if j["kind"] == kind]
    meta = read_checkpoint_meta(JobQueue(lab).runs / job["id"] / name)
    return {path: tuple(shape) for path, shape in zip(meta["paths"], meta["shapes"])}


def assert_ran_with_provenance(outcome) -> None:
    """Every job succeeded and seed 0 has results with their provenance (job, checkpoint, evaluation hash)."""
    assert outcome.jobs and all(j["state"] == "succeeded" for j in outcome.jobs), outcome.jobs
    [seed] = [s for s in outcome.card.results.seeds if s.seed == 0]
    [evaluate] = [j for j in outcome.jobs if j["kind"] == "evaluate"]
    assert seed.provenance.job_id == evaluate["id"]  # the card's own evaluation wrote them
    assert seed.provenance.checkpoint_hash and seed.provenance.eval_config_hash
    assert outcome.composite is not None


async def run_pair(lab: Path, design: Design) -> tuple[Outcome, Outcome]:
    """The design (card b1), then its matched control (card b2) in the same lab, one episode per density;
    both ran every job and have seed-0 results with their own provenance."""
    outcomes = (await build_and_run(lab, design, episodes=1),
                await build_and_run(lab, control("ppo-privileged-b2"), episodes=1))
    for outcome in outcomes:
        assert_ran_with_provenance(outcome)
    return outcomes

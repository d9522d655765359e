"""Inference-time cards: a frozen checkpoint (another card's evaluated seed) evaluated under filters.

`resolve` finds the checkpoint through the lab's own records — the card's results provenance names
the evaluate job, whose spec names the train job, whose result names the file — and checks that the
file exists and carries the hash the card recorded. It runs in the server process (numpy only, no
JAX); the evaluate job verifies the file's contents again before it loads it (`navlab.lab.pipeline`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cards.errors import UnknownCard
from cards.store import CardStore
from navlab.lab.jobs import JobQueue
from navlab.lab.replicates import seed_result
from navlab.lab.workspace import ExperimentConfig, WorkspaceError

RESULT_CLASS_TRAINED = "trained"
RESULT_CLASS_INFERENCE = "inference-time"


def result_class(config: ExperimentConfig) -> str:
    return RESULT_CLASS_INFERENCE if config.inference_time else RESULT_CLASS_TRAINED


def stored_hash(path: Path) -> str:
    """The content hash a checkpoint file carries (`navlab.sim.checkpoints` writes it as ``__hash__``)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return bytes(z["__hash__"]).decode()
    except (OSError, KeyError, ValueError) as exc:
        raise WorkspaceError(f"frozen checkpoint {str(path)!r} is not a readable navlab checkpoint ({exc})") from None


def resolve(cards: CardStore, queue: JobQueue, config: ExperimentConfig) -> dict[str, Any]:
    """{'card', 'seed', 'train_job', 'checkpoint', 'checkpoint_hash', 'config'} of the config's frozen
    checkpoint, or WorkspaceError saying what is wrong and what to do."""
    frozen = config.frozen
    if frozen is None:
        raise WorkspaceError("the configuration has no `frozen` checkpoint; it is no inference-time card")
    where = f"frozen = {{card = {frozen.card!r}, seed = {frozen.seed}}}"
    try:
        card = cards.get(frozen.card)
    except UnknownCard:
        raise WorkspaceError(f"{where}: there is no card {frozen.card!r}; name an existing card with an evaluated "
                             "seed (list cards with the cardstore)") from None
    if card.result_class == RESULT_CLASS_INFERENCE:
        raise WorkspaceError(f"{where}: card {frozen.card!r} is itself inference-time; freeze the trained card "
                             "whose checkpoint it evaluated")
    record = next((s for s in card.results.seeds if s.seed == frozen.seed), None)
    if record is None:
        evaluated = sorted(s.seed for s in card.results.seeds)
        raise WorkspaceError(f"{where}: card {frozen.card!r} has no evaluated seed {frozen.seed} (evaluated seeds: "
                             f"{evaluated or 'none'}); name an evaluated seed, or wait for its evaluation")
    try:
        evaluation = queue.get(record.provenance.job_id)
        train = queue.get(evaluation.spec["train_job"])
    except Exception:  # an unknown job id, or an evaluation that names no train job
        raise WorkspaceError(f"{where}: the evaluate job {record.provenance.job_id!r} recorded in the card's results "
                             "or its train job is not in this lab's queue; freeze a card trained in this lab") from None
    checkpoint = Path(seed_result(train.result or {}, frozen.seed).get("checkpoint", ""))
    if train.state != "succeeded" or not checkpoint.is_file():
        raise WorkspaceError(f"{where}: train job {train.id} ({train.state}) has no checkpoint file "
                             f"{str(checkpoint) or '(none recorded)'}; name a seed whose checkpoint is still in the lab")
    found, recorded = stored_hash(checkpoint), record.provenance.checkpoint_hash
    if found != recorded:
        raise WorkspaceError(f"{where}: checkpoint {checkpoint} carries hash {found[:16]}…, but card "
                             f"{frozen.card!r} recorded {recorded[:16]}… for seed {frozen.seed}: the file changed "
                             "since it was evaluated; it cannot be frozen (name another seed or retrain it)")
    return {"card": frozen.card, "seed": frozen.seed, "train_job": train.id, "checkpoint": str(checkpoint),
            "checkpoint_hash": recorded, "config": train.spec["config"]}

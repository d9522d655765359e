"""A card's seeds trained as ONE train job: which paradigms can, and one seed's part of such a job.

A train job's spec names one ``seed`` or several ``seeds``. A multi-seed job trains them as one program
(`navlab.sim.train.seeds.fit_seeds`: compiled once, the seeds vmapped side by side) and writes each
seed's checkpoint as a one-seed job would (``seed<N>/policy.npz`` in its run directory, with its own
hash); its result holds each seed's one-seed result under ``per_seed``. Each seed keeps its own
evaluate job, which depends on the train job, so a failed or cancelled multi-seed job fails its
seeds' evaluations as any dependency does, and relaunching it retrains all of them.

No JAX here: the server process imports this module.
"""

from __future__ import annotations

from typing import Any

from navlab.lab.workspace import ExperimentConfig
from navlab.sim.errors import NavlabError

#: Paradigms whose trainer is one host-loop `Trainer` (`fit`), so its seeds train as one program.
#: DAgger is not: each seed's rounds (fit, roll out, relabel, aggregate) grow its own dataset.
TOGETHER = ("pil-control", "pil-trajectory", "iql", "ppo", "ppo-privileged")


def trains_together(config: ExperimentConfig) -> bool:
    """Several seeds of this configuration go into one train job (an inference-time card trains nothing)."""
    return config.paradigm in TOGETHER and not config.inference_time


def train_seeds(spec: dict[str, Any]) -> list[int]:
    """The seeds a train job's spec trains ([] for a spec naming none)."""
    if spec.get("seeds") is not None:
        return [int(s) for s in spec["seeds"]]
    return [int(spec["seed"])] if spec.get("seed") is not None else []


def seed_result(result: dict[str, Any], seed: int | None) -> dict[str, Any]:
    """What a succeeded train job's ``result`` holds for ``seed`` (``checkpoint``, ``checkpoint_hash``, its
    metrics): a one-seed job's result itself, a multi-seed job's entry for that seed."""
    per_seed = result.get("per_seed")
    if per_seed is None:
        return result
    if seed is None or str(seed) not in per_seed:
        raise NavlabError(f"this train job trained seeds {sorted(int(s) for s in per_seed)}, not seed {seed}; "
                          "name one of them, or the train job of that seed")
    return per_seed[str(seed)]

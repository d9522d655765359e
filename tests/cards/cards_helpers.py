"""Helpers for the cards tests: a frozen clock, canned planning parts and seed results."""

from __future__ import annotations

import itertools


DENS = (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)
ANCHOR = {0.01: 90, 0.02: 80, 0.04: 70, 0.08: 60, 0.12: 50, 0.16: 40}  # composite 530/9 = 58.888...
PROV = {"job_id": "job-1", "checkpoint_hash": "ab" * 16, "eval_config_hash": "cd" * 16}


class Clock:
    """A frozen clock that ticks one second per call."""

    def __init__(self):
        self._n = itertools.count()

    def __call__(self) -> str:
        n = next(self._n)
        return f"2026-01-01T00:{n // 60:02d}:{n % 60:02d}+00:00"


def seed_result(seed: int, success: list[int], episodes: int = 100, **custom) -> dict:
    return {
        "seed": seed,
        "densities": [
            {"density": d, "episodes": episodes, "success": s, "collision": episodes - s} for d, s in zip(DENS, success)
        ],
        "custom_metrics": custom,
    }


def planning(clause: dict | None = None, seeds=(0, 1, 2)) -> dict:
    return {
        "motivation": {"text": "Anchor collapses at high density; entropy may help."},
        "design": {"axis": {"name": "entropy_cost", "from": "0.01", "to": "0.03"}, "seed_plan": {"seeds": list(seeds)}},
        "expectation": {
            "prediction": "Composite rises by at least 1 point over the anchor.",
            "clause": clause or {
                "prose": "falsified unless mean composite exceeds the anchor by 1.0",
                "metric": "composite", "comparator": ">=", "threshold": 1.0,
                "reference": "anchor", "aggregation": "mean",
            },
        },
    }

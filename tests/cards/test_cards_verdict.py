import math

import pytest

from cards.models import FalsificationClause, Interval
from cards.verdict import compute_verdict


def clause(**kw) -> FalsificationClause:
    base = {"prose": "p", "metric": "composite", "comparator": ">=", "threshold": 1.0, "reference": "anchor", "aggregation": "mean"}
    return FalsificationClause.model_validate(base | kw)


CASES = [
    # (clause kwargs, per_seed, interval, ref, expected)
    ({}, {0: 61.0, 1: 60.0, 2: 59.0}, None, 58.0, "not_falsified"),          # mean 60 − 58 = 2 ≥ 1
    ({}, {0: 59.0, 1: 58.5, 2: 58.5}, None, 58.0, "falsified"),              # mean 58.667 − 58 = 0.667 < 1
    ({}, {0: 70.0}, None, 58.0, "inconclusive"),                              # seeds 1, 2 missing
    ({}, {}, None, 58.0, "inconclusive"),                                     # no results
    ({}, {0: 70.0, 1: 70.0, 2: 70.0}, None, None, "inconclusive"),            # reference unavailable
    ({"aggregation": "every_seed"}, {0: 60.0, 1: 58.5, 2: 61.0}, None, 58.0, "falsified"),   # seed 1: 0.5 < 1
    ({"aggregation": "every_seed"}, {0: 58.5}, None, 58.0, "falsified"),      # fails early, no seed can rescue
    ({"aggregation": "every_seed"}, {0: 60.0, 1: 59.5, 2: 61.0}, None, 58.0, "not_falsified"),
    ({"aggregation": "ci_lower"}, {0: 60.0, 1: 60.0, 2: 60.0}, Interval(low=59.5, high=61), 58.0, "not_falsified"),  # 1.5 ≥ 1
    ({"aggregation": "ci_lower"}, {0: 60.0, 1: 60.0, 2: 60.0}, Interval(low=58.5, high=61), 58.0, "inconclusive"),   # [0.5, 3]
    ({"aggregation": "ci_lower"}, {0: 58.0, 1: 58.0, 2: 58.0}, Interval(low=57.0, high=58.8), 58.0, "falsified"),    # [−1, 0.8]
    ({"aggregation": "ci_upper", "comparator": "<", "threshold": 0.0}, {0: 50.0, 1: 50.0, 2: 50.0},
     Interval(low=49, high=57), 58.0, "not_falsified"),                                                              # upper −1 < 0
    ({"reference": "none", "comparator": ">", "threshold": 80.0}, {0: 81.0, 1: 82.0, 2: 80.5}, None, None, "not_falsified"),
    ({"metric": "retention_ratio", "reference": "none", "threshold": 0.5}, {0: math.nan, 1: 0.6, 2: 0.7}, None, None, "inconclusive"),
]


@pytest.mark.parametrize("kw, per_seed, interval, ref, expected", CASES)
def test_verdict_cases(kw, per_seed, interval, ref, expected):
    report = compute_verdict(clause(**kw), [0, 1, 2], per_seed, interval, ref, None if ref is not None else "no anchor")
    assert report.verdict == expected, report.reason


def test_verdict_reports_value_and_reason():
    r = compute_verdict(clause(), [0, 1, 2], {0: 61.0, 1: 60.0, 2: 59.0}, None, 58.0, None)
    assert r.value == pytest.approx(2.0)
    assert r.reason == "mean over 3 seeds: composite − anchor = 2, >= 1"
    assert r.seeds_used == [0, 1, 2] and r.reference_value == 58.0

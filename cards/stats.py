"""Statistics of the evaluation sweep: composite, stratified percentile bootstrap, Student-t interval.

Conventions (paper §3; docs/architecture.md §5 and §8):

- Densities δ ∈ (0.01, 0.02, 0.04, 0.08, 0.12, 0.16); S.δ = success % at δ.
- composite = (S.01 + S.02 + S.04 + 1.5 S.08 + 2 S.12 + 2.5 S.16) / 9.
- retention ratio R = S.16 / S.04 (a fraction; undefined when S.04 = 0).

What the bootstrap resamples. The store keeps, per seed and density, the episode count n and the
number of successes k, not the episode list. An episode is a Bernoulli outcome, so resampling the n
episodes of one (seed, density) stratum with replacement is exactly a draw k* ~ Binomial(n, k/n).
One bootstrap replicate draws every (seed, density) stratum independently, recomputes each seed's
metric from its resampled S*, and averages over the recorded seeds (the seeds themselves are kept,
each being its own stratum). The 95 % interval is the 2.5th and 97.5th percentile of B replicates
(default B = 2000, numpy `default_rng(seed)`, default seed 0, so results are deterministic).
This interval measures episode noise; the Student-t interval over the seed values
(mean ± t_{0.975, n-1} · sd / √n, needs ≥ 2 seeds) measures seed-to-seed variation. Both are reported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

DENSITIES: tuple[float, ...] = (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)
WEIGHTS: tuple[float, ...] = (1.0, 1.0, 1.0, 1.5, 2.0, 2.5)
_W = np.asarray(WEIGHTS) / sum(WEIGHTS)
_I04 = DENSITIES.index(0.04)
_I16 = DENSITIES.index(0.16)

DEFAULT_RESAMPLES = 2000
DEFAULT_SEED = 0

# Two-sided 95 % Student-t critical values t_{0.975, df}, df = 1..30.
_T975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)


def composite(success_pct: Sequence[float] | np.ndarray) -> float | np.ndarray:
    """Composite of success percentages in density order; works on the last axis of an array [..., 6]."""
    arr = np.asarray(success_pct, dtype=float)
    if arr.shape[-1] != len(DENSITIES):
        raise ValueError(f"composite needs {len(DENSITIES)} densities on the last axis, got shape {arr.shape}")
    out = arr @ _W
    return float(out) if out.ndim == 0 else out


def retention_ratio(success_pct: np.ndarray) -> np.ndarray:
    """R = S.16 / S.04 on the last axis; NaN where S.04 = 0."""
    arr = np.asarray(success_pct, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(arr[..., _I04] > 0, arr[..., _I16] / arr[..., _I04], np.nan)


def metric_of(success_pct: np.ndarray, metric: str, density: float | None = None) -> np.ndarray:
    """The clause metric from success % [..., 6]: composite, success_at_density or retention_ratio."""
    arr = np.asarray(success_pct, dtype=float)
    if metric == "composite":
        return np.asarray(composite(arr))
    if metric == "success_at_density":
        return arr[..., DENSITIES.index(density)]
    if metric == "retention_ratio":
        return retention_ratio(arr)
    raise ValueError(f"metric {metric!r} is not computed from success rates")


def t_critical(df: int) -> float:
    """Two-sided 95 % Student-t critical value (table to df 30, then interpolated toward 1.96)."""
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    if df <= 30:
        return _T975[df - 1]
    return 1.95996 + 2.4 / df  # within 0.002 of the exact value for df > 30


def t_interval(values: Sequence[float]) -> tuple[float, float] | None:
    """mean ± t·sd/√n over seed values (sample sd, ddof=1); None with fewer than two finite values."""
    arr = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if arr.size < 2:
        return None
    mean = float(arr.mean())
    half = t_critical(arr.size - 1) * float(arr.std(ddof=1)) / math.sqrt(arr.size)
    return mean - half, mean + half


def bootstrap_success(
    successes: np.ndarray, episodes: np.ndarray, resamples: int = DEFAULT_RESAMPLES, seed: int = DEFAULT_SEED
) -> np.ndarray:
    """Resampled success % of shape [B, seeds, 6] from counts [seeds, 6] (Binomial per stratum)."""
    k = np.asarray(successes, dtype=np.int64)
    n = np.asarray(episodes, dtype=np.int64)
    rng = np.random.default_rng(seed)
    draws = rng.binomial(n[None, :, :], k[None, :, :] / n[None, :, :], size=(resamples, *k.shape))
    return 100.0 * draws / n[None, :, :]


def percentile_interval(replicates: np.ndarray) -> tuple[float, float] | None:
    """(2.5th, 97.5th) percentile of finite replicates; None when none are finite."""
    finite = replicates[np.isfinite(replicates)]
    if finite.size == 0:
        return None
    lo, hi = np.percentile(finite, [2.5, 97.5])
    return float(lo), float(hi)


def summarize(
    successes: np.ndarray,
    episodes: np.ndarray,
    metric: str = "composite",
    density: float | None = None,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> dict:
    """Per-seed values, mean over seeds, bootstrap 95 % CI and t 95 % CI of one metric.

    `successes` and `episodes` are [seeds, 6] in density order. Returns a dict with keys
    per_seed (list), mean, bootstrap_ci (tuple or None), t_ci (tuple or None).
    """
    k = np.asarray(successes, dtype=float)
    n = np.asarray(episodes, dtype=float)
    per_seed = metric_of(100.0 * k / n, metric, density)
    finite = per_seed[np.isfinite(per_seed)]
    mean = float(finite.mean()) if finite.size == len(per_seed) and finite.size else float("nan")
    reps = metric_of(bootstrap_success(k, n, resamples, seed), metric, density)  # [B, seeds]
    with np.errstate(invalid="ignore"):
        rep_means = reps.mean(axis=1)
    return {
        "per_seed": [float(v) for v in per_seed],
        "mean": mean,
        "bootstrap_ci": percentile_interval(rep_means),
        "t_ci": t_interval(per_seed.tolist()),
    }

"""Plots people look at: density-success profiles of cards against their anchor (PNG, matplotlib)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from navlab.config import EVAL_DENSITIES  # noqa: E402


def density_profile_png(cards, anchor, out_dir: Path) -> Path:
    """Success % per evaluation density for each card (mean over its seeds) and the stream anchor."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    if anchor is not None:
        ys = [anchor.profile.get(d, float("nan")) for d in EVAL_DENSITIES]
        ax.plot(EVAL_DENSITIES, ys, "k--", marker="s", label=f"anchor ({anchor.composite:.1f})" if anchor.composite
                else "anchor")
    for card in cards:
        stats = card.results.statistics
        if stats is None:
            continue
        ys = [stats.per_density_mean.get(d, float("nan")) for d in EVAL_DENSITIES]
        ax.plot(EVAL_DENSITIES, ys, marker="o",
                label=f"{card.card_id} ({stats.composite.mean:.1f}, {stats.n_seeds} seed{'s' * (stats.n_seeds != 1)})")
    ax.set_xlabel("tree density δ (trees / m²)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.set_xticks(EVAL_DENSITIES)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("density–success profile")
    fig.tight_layout()
    name = hashlib.sha256("|".join(c.card_id + c.head_hash for c in cards).encode()).hexdigest()[:12]
    path = out_dir / f"profile-{name}.png"
    fig.savefig(path)
    plt.close(fig)
    return path

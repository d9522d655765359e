"""Top-down PNG of an episode: room, trees, start, goal, the driven path and the LiDAR at one step."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from navlab.sim.config import EnvConfig, default_config


def render_episode(trees: Any, start: Any, goal: Any, path: Any = None, *, lidar_step: int | None = None,
                   lidar_ranges: Any = None, yaws: Any = None, config: EnvConfig | None = None,
                   mask: Any = None, title: str = "", out: str | Path | None = None) -> str | bytes:
    """trees [M, 2] (padded slots outside the room are skipped, or give mask [M]), start [2], goal [2],
    path [T, 2] world positions, yaws [T]; LiDAR rays drawn from path[lidar_step] with
    lidar_ranges [n_beams] metres (or computed from the geometry). Returns ``out`` (PNG written) or
    the PNG bytes when ``out`` is None."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    cfg = config or default_config()
    trees = np.asarray(trees, np.float32)
    keep = np.asarray(mask, bool) if mask is not None else np.all((trees > -cfg.room_size) & (trees < 2 * cfg.room_size), 1)
    L = cfg.room_size
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    ax.add_patch(Rectangle((0, 0), L, L, fill=False, lw=2, color="k"))
    for x, y in trees[keep]:
        ax.add_patch(Circle((x, y), cfg.tree_radius, color="forestgreen"))
    if path is not None:
        p = np.asarray(path)
        ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=1.5, label="path")
        if lidar_step is not None:
            k = int(np.clip(lidar_step, 0, len(p) - 1))
            yaw = float(np.asarray(yaws)[k]) if yaws is not None else 0.0
            if lidar_ranges is None:
                import jax.numpy as jnp
                from navlab.sim import lidar
                lidar_ranges = np.asarray(lidar.cast(jnp.asarray(p[k]), jnp.float32(yaw), jnp.asarray(trees), cfg))
            r = np.asarray(lidar_ranges)
            ang = yaw + 2 * np.pi * np.arange(len(r)) / len(r)
            for a, d in zip(ang, r):
                ax.plot([p[k, 0], p[k, 0] + d * np.cos(a)], [p[k, 1], p[k, 1] + d * np.sin(a)], color="orange", lw=0.5, alpha=0.7)
            ax.add_patch(Circle(tuple(p[k]), cfg.robot_radius, color="tab:blue", alpha=0.6))
    ax.plot(*np.asarray(start), "o", color="tab:blue", ms=8, label="start")
    ax.add_patch(Circle(tuple(np.asarray(goal)), cfg.goal_radius, color="crimson", alpha=0.5))
    ax.plot(*np.asarray(goal), "*", color="crimson", ms=12, label="goal")
    ax.set_xlim(-0.5, L + 0.5); ax.set_ylim(-0.5, L + 0.5); ax.set_aspect("equal")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    if out is None:
        return buf.getvalue()
    Path(out).write_bytes(buf.getvalue())
    return str(out)

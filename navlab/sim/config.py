"""Configuration of the navigation environment, the privileged planner and the expert.

Everything here is a frozen dataclass from a ``default_*`` function; change it with
``dataclasses.replace`` (or ``cfg.replace(...)``), never by mutation. Trainer hyperparameters
live with the trainers, not here. Values are the pinned envelope of docs/architecture.md §8 unless the
docstring says a value is ours (documented choice, free to change outside the envelope).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from navlab.sim.errors import ConfigError, DensityError

MAX_DENSITY = 0.5
EVAL_DENSITIES = (0.01, 0.02, 0.04, 0.08, 0.12, 0.16)


@dataclasses.dataclass(frozen=True)
class RewardScales:
    """Scales of the named reward terms (paper appendix B, PPO table)."""

    goal: float = 250.0  # + on success
    progress: float = 50.0  # x reduction of goal distance [m] this step
    collision: float = -10.0
    fall: float = -50.0
    smoothness: float = -1.0  # x ||c_t - c_{t-1}||^2

    def replace(self, **kw: Any) -> "RewardScales":
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The environment (the envelope: docs/architecture.md §8).

    Our choices (not pinned): ``clearance`` (start/goal keep 0.5 m between the robot disc and any
    tree or wall), ``min_start_goal`` (10 m straight-line start-goal distance), ``max_trees``
    (padding: ``None`` derives ceil(lambda + 6 sqrt(lambda)) for the density, rounded up to 8).
    """

    room_size: float = 30.0
    tree_radius: float = 0.3
    robot_radius: float = 0.3
    density: float = 0.04
    max_trees: int | None = None
    ctrl_dt: float = 0.02
    episode_steps: int = 3000
    goal_radius: float = 0.5
    n_beams: int = 64
    lidar_range: float = 10.0
    vx_range: tuple[float, float] = (0.0, 1.5)
    vy_range: tuple[float, float] = (-0.6, 0.6)
    vyaw_range: tuple[float, float] = (-1.2, 1.2)
    goal_dist_norm: float = 30.0 * math.sqrt(2.0)
    clearance: float = 0.5
    min_start_goal: float = 10.0
    body: str = "kinematic"
    rewards: RewardScales = RewardScales()

    def replace(self, **kw: Any) -> "EnvConfig":
        return dataclasses.replace(self, **kw)

    @property
    def obs_size(self) -> int:
        return 2 + self.n_beams + 9

    @property
    def n_trees_padded(self) -> int:
        """The fixed tree-array length (static shape) for this config."""
        return self.max_trees if self.max_trees is not None else max_trees_for(self.density)


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Privileged planner: a 0.2 m occupancy grid inflated by the robot radius (envelope), plus our
    soft clearance band: entering a cell within ``margin`` of the inflated obstacles costs
    ``margin_weight`` times more, so shortest paths keep off the trees where room allows."""

    resolution: float = 0.2
    margin: float = 0.3
    margin_weight: float = 3.0
    check_every: int = 16  # relaxation sweeps between convergence checks

    def replace(self, **kw: Any) -> "PlannerConfig":
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Pure Pursuit on the planner's path (envelope: lookahead 3.0 m, kp 1, speed scaled by
    max(cos theta_err, MAF) and a goal slowdown). ``maf`` 0.3 = smooth, 0.0 = stop-and-rotate.
    Our choices: max speeds, slowdown distance, the line-of-sight check of the lookahead point."""

    lookahead: float = 3.0
    kp: float = 1.0
    maf: float = 0.3
    v_max: float = 1.0
    w_max: float = 1.2
    slowdown_dist: float = 1.5
    slowdown_min: float = 0.3
    path_cells: int = 24  # cells of path extracted per step by descending the distance field
    los_margin: float = 0.15  # line of sight needs robot disc + this clear of every tree
    safety_margin: float = 0.05  # straight-ahead probe keeps robot disc + this off trees
    safety_horizon: float = 1.0  # s: vx <= free length ahead / horizon

    def replace(self, **kw: Any) -> "ExpertConfig":
        return dataclasses.replace(self, **kw)


def default_config() -> EnvConfig:
    """The pinned environment at the training density 0.04."""
    return EnvConfig()


def default_planner_config() -> PlannerConfig:
    return PlannerConfig()


def default_expert_config() -> ExpertConfig:
    return ExpertConfig()


def validate_density(density: Any) -> float:
    """Return ``density`` as a float or raise DensityError if it is not in (0, 0.5]."""
    try:
        d = float(density)
    except (TypeError, ValueError):
        raise DensityError(
            f"density {density!r} is not a number; give trees per m^2 in (0, {MAX_DENSITY}], "
            f"e.g. 0.04 (training) or one of {EVAL_DENSITIES}"
        ) from None
    if not (0.0 < d <= MAX_DENSITY) or math.isnan(d):
        raise DensityError(
            f"density {density!r} is outside (0, {MAX_DENSITY}] trees per m^2; use e.g. 0.04 "
            f"(training) or one of the evaluation densities {EVAL_DENSITIES}"
        )
    return d


def max_trees_for(density: float, room_size: float = 30.0) -> int:
    """Padding length: ceil(lambda + 6 sqrt(lambda)), lambda = density * area, rounded up to 8."""
    lam = validate_density(density) * room_size * room_size
    n = math.ceil(lam + 6.0 * math.sqrt(lam) + 1.0)
    return int(8 * math.ceil(n / 8))


def validate_env_config(cfg: EnvConfig) -> EnvConfig:
    """Check an EnvConfig's ranges; return it unchanged or raise ConfigError."""
    validate_density(cfg.density)
    if cfg.max_trees is not None and cfg.max_trees < 1:
        raise ConfigError(f"max_trees {cfg.max_trees!r} must be a positive int or None (derived)")
    if cfg.episode_steps < 1:
        raise ConfigError(f"episode_steps {cfg.episode_steps!r} must be >= 1 (envelope: 3000)")
    if cfg.n_beams < 1:
        raise ConfigError(f"n_beams {cfg.n_beams!r} must be >= 1 (envelope: 64)")
    return cfg

"""The inference-time filters' names and configurations, without JAX.

One place for what a workspace may write in ``filters = [{name = ..., params = {...}}]``: the
registry ``FILTER_CONFIGS`` maps each filter's name to its config dataclass, whose fields (with a
unit, a range and a line of help in their metadata) are the filter's parameters. The lab checks
a configuration against it in the server process (no JAX there); `navlab.sim.filters` builds the
JAX functions on the same classes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from navlab.sim.errors import ConfigError


def param(default: float, lo: float, hi: float, unit: str, doc: str, *, lo_open: bool = False) -> Any:
    """A filter parameter: a float field with its allowed range [lo, hi] ((lo, hi] when lo_open)."""
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "unit": unit,
                                                        "doc": doc})


def _range_text(meta: dict) -> str:
    hi = "∞)" if math.isinf(meta["hi"]) else f"{meta['hi']:.6g}]"
    return f"{'(' if meta['lo_open'] else '['}{meta['lo']:.6g}, {hi}"


def _in_range(value: float, meta: dict) -> bool:
    above = value > meta["lo"] if meta["lo_open"] else value >= meta["lo"]
    return above and value <= meta["hi"]


def describe(cls: type) -> dict[str, str]:
    """{parameter: 'help (unit, in range, default d)'} of a filter's config class."""
    return {f.name: f"{f.metadata['doc']} ({f.metadata['unit']}, in {_range_text(f.metadata)}, default {f.default:.6g})"
            for f in dataclasses.fields(cls)}


def validate(config: Any) -> Any:
    """Raise :class:`ConfigError` on a field outside its range; return the config."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if not _in_range(value, f.metadata):
            raise ConfigError(f"{f.name} {value!r} must be in {_range_text(f.metadata)} ({f.metadata['unit']}); "
                              f"{f.metadata['doc']}")
    return config


@dataclasses.dataclass(frozen=True)
class CollisionConeConfig:
    """Collision-cone velocity filter: slows the planar command when LiDAR sees an obstacle in its cone.

    Beams within ±half_angle of the planar velocity's direction form the cone; robot_radius + margin
    is subtracted from the nearest range in the cone to get the free distance d; max_decel (the
    deceleration cap) and reaction_time set the largest speed from which the robot can still stop
    within d: v_max = a (−t_r + sqrt(t_r² + 2 d / a)).
    """

    half_angle: float = param(math.radians(30.0), 0.0, math.pi, "rad", "half-angle of the cone around the heading",
                              lo_open=True)
    robot_radius: float = param(0.3, 0.0, 10.0, "m", "robot radius subtracted from the nearest range")
    margin: float = param(0.1, 0.0, 10.0, "m", "safety margin subtracted from the nearest range")
    max_decel: float = param(1.0, 0.0, math.inf, "m/s²", "deceleration cap", lo_open=True)
    reaction_time: float = param(0.02, 0.0, 10.0, "s", "delay before braking starts")

    def validate(self) -> "CollisionConeConfig":
        return validate(self)


#: Every built-in filter: its one name (hyphenated, like the other component names) -> config class.
FILTER_CONFIGS: dict[str, type] = {"collision-cone": CollisionConeConfig}


def summary(cls: type) -> str:
    """The first line of a config class's docstring: the filter in one sentence."""
    return (cls.__doc__ or "").strip().split("\n")[0]


def filter_config(name: str, params: dict[str, Any] | None = None) -> Any:
    """The validated config of filter ``name`` with ``params`` over its defaults.

    An unknown filter, an unknown parameter, a value that is not a number, or one out of range is a
    :class:`ConfigError` that names the valid parameters and their ranges.
    """
    if name not in FILTER_CONFIGS:
        raise ConfigError(f"filter {name!r} is unknown; registered filters: {', '.join(sorted(FILTER_CONFIGS))}")
    cls = FILTER_CONFIGS[name]
    valid = "; ".join(f"{k}: {v}" for k, v in describe(cls).items())
    fields = {f.name for f in dataclasses.fields(cls)}
    values = {}
    for key, value in (params or {}).items():
        if key not in fields:
            raise ConfigError(f"filter {name!r} has no parameter {key!r}; its parameters are {valid}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"filter {name!r} parameter {key!r} is {value!r}; it must be a finite number. "
                              f"Its parameters are {valid}")
        values[key] = float(value)
    try:
        return validate(cls(**values))
    except ConfigError as exc:
        raise ConfigError(f"filter {name!r}: {exc}. Its parameters are {valid}") from None

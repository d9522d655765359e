"""Body registry: name -> (factory, default config). ``make_body("kinematic")``."""

from __future__ import annotations

from typing import Any, Callable

from navlab.bodies.base import Body
from navlab.bodies.kinematic import KinematicBody, KinematicConfig, KinematicState
from navlab.errors import UnknownBodyError

_REGISTRY: dict[str, tuple[Callable[..., Body], Callable[[], Any]]] = {}


def register_body(name: str, factory: Callable[..., Body], default_config: Callable[[], Any]) -> None:
    """Register ``factory(config, dt=...) -> Body`` under ``name``."""
    _REGISTRY[name] = (factory, default_config)


def body_names() -> list[str]:
    return sorted(_REGISTRY)


def make_body(name: str, config: Any = None, dt: float = 0.02) -> Body:
    """Build the body ``name`` (its default config unless one is given)."""
    if name not in _REGISTRY:
        raise UnknownBodyError(
            f"unknown body {name!r}; valid bodies: {', '.join(body_names())} "
            "(the go1 MJX body is not implemented yet)"
        )
    factory, default = _REGISTRY[name]
    return factory(config if config is not None else default(), dt=dt)


register_body("kinematic", KinematicBody, KinematicConfig)

__all__ = ["Body", "KinematicBody", "KinematicConfig", "KinematicState", "body_names",
           "make_body", "register_body"]

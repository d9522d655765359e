"""Body registry: name -> (factory, default config). ``make_body("kinematic")``, ``make_body("go1")``.

``go1`` (the MJX Go1 under a frozen locomotion policy) is imported on first use, so importing this
package stays free of MuJoCo / MJX.
"""

from __future__ import annotations

from typing import Any, Callable

from navlab.sim.bodies.base import Body
from navlab.sim.bodies.kinematic import KinematicBody, KinematicConfig, KinematicState
from navlab.sim.errors import UnknownBodyError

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
            f"unknown body {name!r}; valid bodies: {', '.join(body_names())}"
        )
    factory, default = _REGISTRY[name]
    return factory(config if config is not None else default(), dt=dt)


def _go1_factory(config: Any = None, dt: float = 0.02) -> Body:
    from navlab.sim.bodies.go1 import Go1Body

    return Go1Body(config, dt=dt)


def _go1_config() -> Any:
    from navlab.sim.bodies.go1 import Go1Config

    return Go1Config()


register_body("kinematic", KinematicBody, KinematicConfig)
register_body("go1", _go1_factory, _go1_config)

__all__ = ["Body", "KinematicBody", "KinematicConfig", "KinematicState", "body_names",
           "make_body", "register_body"]

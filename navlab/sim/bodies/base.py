"""The body interface: the frozen locomotion layer between a velocity command and a planar pose.

A body is an object with
- ``dt``: control period [s] (one ``step`` = one 50 Hz command),
- ``reset(key, pose) -> body_state``: pose [3] = (x, y, yaw) world frame,
- ``step(body_state, command) -> body_state``: command [3] = (vx, vy, vyaw), body frame, already
  clipped to the envelope's ranges,
- ``pose(body_state) -> [3]`` (x, y, yaw) and ``velocity(body_state) -> [3]`` (body frame),
- ``fallen(body_state) -> [] bool`` (always False for bodies that cannot fall).
``body_state`` is any pytree; all functions are pure and jit/vmap-able. The ``go1`` MJX body
(``navlab.sim.bodies.go1``) implements the same five functions (its state: MJX data, last action, a
latched fall flag and the last finite pose / velocity)."""

from __future__ import annotations

from typing import Any, Protocol

import jax


class Body(Protocol):
    name: str
    dt: float

    def reset(self, key: jax.Array, pose: jax.Array) -> Any: ...

    def step(self, body_state: Any, command: jax.Array) -> Any: ...

    def pose(self, body_state: Any) -> jax.Array: ...

    def velocity(self, body_state: Any) -> jax.Array: ...

    def fallen(self, body_state: Any) -> jax.Array: ...

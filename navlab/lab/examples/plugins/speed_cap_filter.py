"""Example filter plugin: the clearance-gated speed cap (scale vx down near obstacles).

Copy into a workspace's plugins/ and name it in the card's filters:
``filters = [{name = "speed-cap", params = {gate_m = 1.0, min_scale = 0.2}}]``. On a frozen
checkpoint (``frozen = {card = ..., seed = 0}``) this is an inference-time card.
"""

import jax.numpy as jnp

from navlab.lab.components import register


@register("filter", "speed-cap", params={"gate_m": "clearance under which vx is scaled down (m, 1.0)",
                                         "min_scale": "smallest factor on vx, at zero clearance (0.2)"},
          description="scale vx by clearance / gate when the nearest LiDAR return is under the gate")
def speed_cap(gate_m=1.0, min_scale=0.2):
    """Returns filt(obs [75], command [3]) -> command [3] (one observation, pure JAX)."""

    def filt(obs, command):
        nearest_m = jnp.min(obs[2:66]) * 10.0  # LiDAR values are range / 10 m
        factor = jnp.clip(nearest_m / gate_m, min_scale, 1.0)
        return command.at[0].multiply(factor)

    return filt

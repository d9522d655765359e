"""Example reward-term plugin: a penalty for driving fast while the nearest obstacle is close.

Copy into a workspace's plugins/ and give it a scale in the card's ``reward`` table:
``reward = {clearance = 0.5}`` (the term is ≤ 0; the scale multiplies it as it is).
"""

import jax.numpy as jnp

from navlab.lab.components import register


@register("reward_term", "clearance", description="-(forward speed) where the nearest return is under 1 m")
def clearance(step):
    """step: the step's quantities (see navlab://plugin-api); returns [B]."""
    nearest_m = jnp.min(step["next_obs"][..., 2:66], axis=-1) * 10.0  # LiDAR values are range / 10 m
    return -step["command"][..., 0] * jnp.clip(1.0 - nearest_m, 0.0, 1.0)

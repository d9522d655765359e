"""Example critic-feature plugin: the paper's critic-only nearest-obstacle clearance descriptor.

The critic (never the actor) reads how far the robot's edge is from the nearest obstacle of the true
map, and the direction of the nearest trunk: privileged geometry that the 64 LiDAR returns give the
actor only coarsely. Copy into a workspace's plugins/ and list it in the card's config:
``critic_features = [{name = "nearest-clearance", params = {scale_m = 2.0}}]`` (ppo or ppo-privileged).
"""

import jax.numpy as jnp

from navlab.lab.components import register


@register("critic_feature", "nearest-clearance", params={"scale_m": "clearance (m) at which the first value saturates (2)"},
          description="clearance to the nearest obstacle (scaled, clipped) and the unit direction to the nearest trunk")
def nearest_clearance(scale_m=2.0):
    """-> feature(q) -> [B, 3]: clip(clearance / scale_m, -1, 1), then the body-frame unit vector to the nearest trunk."""
    def feature(q):
        scaled = jnp.clip(q["clearance"] / scale_m, -1.0, 1.0)
        d = q["nearest_tree"]
        unit = d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-6)
        return jnp.concatenate([scaled[:, None], unit], axis=-1)

    return feature

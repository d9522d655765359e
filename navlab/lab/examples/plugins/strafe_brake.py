"""Example expert-layer plugin: the paper's evasive strafe-and-brake layer on the expert.

When the nearest tree is close and ahead, the expert brakes (vx scaled down) and strafes (vy) away
from it, so the demonstrations carry lateral velocity the student can learn. Copy into a workspace's
plugins/ and add it to the card's dataset (the card then regenerates its demonstrations):
``dataset.expert_layers = [{name = "strafe-brake", params = {within = 1.0}}]``. Give vy DART noise too
(``dataset.action_noise = [0.3, 0.2, 0.5]``): the anchors keep it at 0 because the built-in expert never
strafes, and at paper scale the student of this layer's data then fell 11.7 points (benchmarks/README.md).
"""

import jax.numpy as jnp

from navlab.lab.components import register


@register("expert_layer", "strafe-brake", params={
    "within": "clearance (m) under which the layer acts (1.0)", "cone": "half-angle (rad) counted as ahead (1.0)",
    "strafe": "lateral speed (m/s) at contact (0.5)", "keep": "fraction of vx kept at contact (0.3)"})
def strafe_brake(within=1.0, cone=1.0, strafe=0.5, keep=0.3):
    """Brake and strafe away from a close tree ahead."""

    def layer(q, command):
        # urgency 0 (far, or beside/behind) .. 1 (touching, straight ahead)
        ahead = jnp.clip(1.0 - jnp.abs(q["nearest_bearing"]) / cone, 0.0, 1.0)
        close = jnp.clip(1.0 - q["nearest_dist"] / within, 0.0, 1.0)
        urgency = ahead * close
        away = -jnp.sign(q["nearest_bearing"] + 1e-6)  # tree on the left (+) -> strafe right (-)
        vx = command[0] * (1.0 - (1.0 - keep) * urgency)
        vy = command[1] + away * strafe * urgency
        return jnp.stack([vx, vy, command[2]])  # the lab clips the result to the command box

    return layer

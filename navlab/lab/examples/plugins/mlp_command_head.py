"""Example action head (pil-control, DAgger's student): a two-layer head on the core instead of its
single dense layer, tanh-rescaled into the command box.

Copy into a workspace's plugins/ and set ``network.head = "mlp-command"``.
"""

import jax
import jax.numpy as jnp

from navlab.lab.components import register
from navlab.sim.nets import CMD_HIGH, CMD_LOW

WIDTH = 64


def init(key, core_dim=128):
    """Params of the head (saved in the checkpoint under net["head"])."""
    k1, k2 = jax.random.split(key)
    return {"w1": jax.random.normal(k1, (core_dim, WIDTH)) / jnp.sqrt(core_dim), "b1": jnp.zeros((WIDTH,)),
            "w2": jax.random.normal(k2, (WIDTH, 3)) / jnp.sqrt(WIDTH), "b2": jnp.zeros((3,))}


def apply(params, core):
    """core [..., 128] -> command [..., 3] in the box (vx, vy, vyaw)."""
    u = jnp.tanh(jax.nn.swish(core @ params["w1"] + params["b1"]) @ params["w2"] + params["b2"])
    return jnp.asarray(CMD_LOW) + (u + 1.0) * 0.5 * jnp.asarray(CMD_HIGH - CMD_LOW)


@register("action_head", "mlp-command", description="two dense layers on the core, tanh-rescaled to the box")
def mlp_command():
    return init, apply

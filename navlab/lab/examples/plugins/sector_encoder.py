"""Example encoder plugin: LiDAR pooled into 8 sectors (min and mean per sector), then one dense layer.

Copy into a workspace's plugins/ and set ``network.encoder = "sector-pool"`` in the card's config.
"""

import jax
import jax.numpy as jnp

from navlab.lab.components import register

N_SECTORS, WIDTH = 8, 32


def init(key, obs_dim):
    """Params of the encoder: a pytree (saved in the checkpoint with the core MLP's)."""
    n_in = 2 * N_SECTORS + 2 + 9  # sector min/mean, goal (distance, heading), 3 previous commands
    return {"w": jax.random.normal(key, (n_in, WIDTH)) / jnp.sqrt(n_in), "b": jnp.zeros((WIDTH,))}


def apply(params, obs):
    """obs [..., 75] (normalised) -> features [..., 32 + 2 + 9]."""
    sectors = obs[..., 2:66].reshape(*obs.shape[:-1], N_SECTORS, 64 // N_SECTORS)
    x = jnp.concatenate([sectors.min(-1), sectors.mean(-1), obs[..., 0:2], obs[..., 66:75]], axis=-1)
    return jnp.concatenate([jax.nn.swish(x @ params["w"] + params["b"]), obs[..., 0:2], obs[..., 66:75]], -1)


@register("encoder", "sector-pool", description="LiDAR min/mean over 8 sectors, one dense layer")
def sector_pool():
    return init, apply

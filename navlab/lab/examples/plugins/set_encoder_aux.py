"""Example auxiliary plugin: the paper's permutation-invariant set-encoder auxiliary.

A DeepSets encoder reads the 64 LiDAR returns as a set of points (x, y, hit) — the same function of the
set whatever the beams' order — and is trained to predict the nearest return (its range and position).
The policy's core (its last hidden layer, 128) is trained, through a linear probe, to agree with the set
embedding, so the core carries a permutation-invariant summary of the obstacles. Copy into a workspace's
plugins/ and list it: ``network.auxiliary = [{name = "set-encoder", weight = 0.1, params = {width = 64}}]``.
The set encoder and probe are trained with the policy and are not in its checkpoint.
"""

import jax
import jax.numpy as jnp

from navlab.lab.components import register

ANGLES = 2.0 * jnp.pi * jnp.arange(64) / 64  # beam i at 2πi/64, counter-clockwise from forward


def _dense(key, n_in, n_out):
    return {"w": jax.random.normal(key, (n_in, n_out)) / jnp.sqrt(n_in), "b": jnp.zeros((n_out,))}


def points(obs):
    """obs [B, 75] -> the LiDAR set [B, 64, 3]: (x, y) of each return (in 10 m units) and 1 for a hit."""
    r = obs[..., 2:66]
    return jnp.stack([r * jnp.cos(ANGLES), r * jnp.sin(ANGLES), (r < 0.999).astype(r.dtype)], axis=-1)


def nearest(obs):
    """obs [B, 75] -> [B, 3]: range, x and y of the nearest return (10 m units): what the set encoder predicts."""
    r = obs[..., 2:66]
    i = jnp.argmin(r, axis=-1)
    rmin = jnp.take_along_axis(r, i[:, None], -1)[:, 0]
    return jnp.stack([rmin, rmin * jnp.cos(ANGLES[i]), rmin * jnp.sin(ANGLES[i])], axis=-1)


@register("auxiliary", "set-encoder",
          params={"width": "DeepSets point-MLP width (64)", "embed": "set embedding size (32)",
                  "agree": "weight of the core-agreement term against the geometric one (1)"},
          description="DeepSets encoder over LiDAR points; the core learns to agree with its embedding")
def set_encoder(width=64, embed=32, agree=1.0):
    width, embed = int(width), int(embed)

    def init(key, dims):
        k = jax.random.split(key, 5)
        return {"phi1": _dense(k[0], 3, width), "phi2": _dense(k[1], width, width),
                "rho": _dense(k[2], 2 * width, embed), "head": _dense(k[3], embed, 3),
                "probe": _dense(k[4], dims["core"], embed)}

    def embed_set(p, obs):
        h = jax.nn.swish(points(obs) @ p["phi1"]["w"] + p["phi1"]["b"])
        h = jax.nn.swish(h @ p["phi2"]["w"] + p["phi2"]["b"])              # [B, 64, width], per point
        pooled = jnp.concatenate([h.mean(axis=-2), h.max(axis=-2)], -1)    # order-free pooling
        return jnp.tanh(pooled @ p["rho"]["w"] + p["rho"]["b"])            # [B, embed]

    def loss(p, batch, forward, key):
        obs = batch["obs"]
        e = embed_set(p, obs)
        geometric = jnp.mean(jnp.square(e @ p["head"]["w"] + p["head"]["b"] - nearest(obs)))
        core = forward(obs)["core"]
        agreement = jnp.mean(jnp.square(core @ p["probe"]["w"] + p["probe"]["b"] - jax.lax.stop_gradient(e)))
        return geometric + agree * agreement

    return init, loss

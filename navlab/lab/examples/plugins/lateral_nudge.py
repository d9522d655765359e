"""Example tracker head (pil-trajectory): the paper's small trained head that adds a lateral nudge after
the Pure Pursuit tracker, whose own vy is always 0.

Copy into a workspace's plugins/ and set ``network.tracker_head = "lateral-nudge"``. The head reads the
core's last hidden layer, the LiDAR ranges and the goal, and adds vy = 0.6 · tanh(·) m/s to the tracked
command (vx and vyaw pass through). It learns from the expert's command; the tracker and the waypoint
network do not learn from it (see navlab.sim.train.trajectory). Its only teacher is the expert's vy: with
the built-in expert (vy always 0) it learns to nudge by ~0 (small scale: mean |vy| ~1e-37, the control's
composite); pair it with demonstrations that move sideways (an expert layer) for a real test.
"""

import jax
import jax.numpy as jnp

from navlab.lab.components import register

WIDTH, VY_MAX = 32, 0.6


def init(key, dims):
    """dims = {"core": 128, "obs": 75, "command": 3}; params are saved in the checkpoint under net["tracker"]."""
    n_in = dims["core"] + 64 + 2  # core features, 64 LiDAR ranges, goal (distance, heading)
    k1, k2 = jax.random.split(key)
    return {"w1": jax.random.normal(k1, (n_in, WIDTH)) / jnp.sqrt(n_in), "b1": jnp.zeros((WIDTH,)),
            "w2": 0.1 * jax.random.normal(k2, (WIDTH, 1)) / jnp.sqrt(WIDTH), "b2": jnp.zeros((1,))}


def apply(params, core, obs, tracked):
    """core [..., 128], obs [..., 75] (normalised), tracked [..., 3] -> command [..., 3] (vy added)."""
    x = jnp.concatenate([core, obs[..., 2:66], obs[..., 0:2]], axis=-1)
    h = jax.nn.swish(x @ params["w1"] + params["b1"])
    vy = VY_MAX * jnp.tanh(h @ params["w2"] + params["b2"])[..., 0]
    return tracked.at[..., 1].add(vy)


@register("tracker_head", "lateral-nudge", description="a lateral velocity added after the Pure Pursuit tracker")
def lateral_nudge():
    return init, apply

"""Example auxiliary plugin: the paper's density-invariance head, as a consistency loss on the core features.

The policy trains at density 0.04 and is evaluated at six. This loss asks the core network (its last
hidden layer, what the head reads) to see the same thing in an observation and in the same observation
as if the forest beyond the nearest trees were sparser or denser: far LiDAR returns thinned to free
space (a tree that is not there) and phantom obstacles added in the far field (a tree that is). Near
returns are left alone: they decide the command, and a policy must not be invariant to them. The
perturbed core is pulled towards the clean one, held fixed (stop-gradient, so the task loss alone
anchors it and nothing collapses):

    loss = E‖core(perturb(obs)) − sg(core(obs))‖² / (Σ_j Var sg(core(obs))_j + 1e-6)

normalised by the clean core's spread so that its scale does not depend on the network's.
The trainer feeds observations normalised per feature, so distances are relative to the minibatch:
a beam's return is "far" when it is beyond that beam's batch mean, "free space" is the farthest value
the batch shows for the beam (its max: the 10 m no-return range when any row sees it), and a phantom
lies between the mean and the max. It has no parameters of its own; it shapes the encoder and the
core, and nothing of it reaches the policy checkpoint.

Weight: keep it small. Adam moves even the parameters only this loss reaches, so its weight counts
more than its size suggests: DAgger at small scale (one seed, 100 episodes a density) scored 41.3 with
weight 0.002 and 20.8 with 0.02, against 38.3 for the control (benchmarks/results/density_invariance_small_w*).
Copy into a workspace's plugins/ and add it to the card's config (PIL control, PIL trajectory, DAgger):
``network.auxiliary = [{name = "density-invariance", weight = 0.002, params = {thin = 0.25, phantoms = 2}}]``.
"""

import jax
import jax.numpy as jnp

from navlab.lab.components import register

LIDAR = slice(2, 66)  # obs[2:66]: the 64 LiDAR beams


def perturb(obs, key, thin, phantoms, width):
    """obs [B, 75] (normalised) as if the far field had another density: far beams thinned to free space
    with probability `thin`, and `phantoms` arcs of `width` beams per row given a far-field obstacle (a
    phantom never moves a return outwards, so near returns stay as they are)."""
    beams = obs[..., LIDAR]
    free, mean = beams.max(axis=0), beams.mean(axis=0)  # per beam, over the minibatch
    k_thin, k_pos, k_rng = jax.random.split(key, 3)
    beams = jnp.where((beams > mean) & (jax.random.uniform(k_thin, beams.shape) < thin), free, beams)
    n_rows, n_beams = beams.shape
    centre = jax.random.randint(k_pos, (n_rows, phantoms), 0, n_beams)
    offset = (jnp.arange(n_beams)[None, None, :] - centre[..., None]) % n_beams
    arc = (offset < width).any(axis=1)  # [B, 64]: the beams a phantom covers
    ranges = mean + jax.random.uniform(k_rng, (n_rows, 1)) * (free - mean)
    beams = jnp.where(arc, jnp.minimum(beams, ranges), beams)
    return obs.at[..., LIDAR].set(beams)


@register("auxiliary", "density-invariance",
          params={"thin": "probability a LiDAR return is thinned to free space (0-1)",
                  "phantoms": "phantom obstacles added per observation (int)",
                  "width": "beams each phantom covers (int)"},
          description="core features invariant to thinned / phantom far-field LiDAR returns (another density)")
def density_invariance(thin=0.25, phantoms=2, width=3):
    thin, phantoms, width = float(thin), int(phantoms), int(width)

    def init(key, dims):
        return {}  # parameter-free: the loss trains the policy's own encoder and core

    def loss(params, batch, forward, key):
        clean = jax.lax.stop_gradient(forward(batch["obs"])["core"])
        moved = forward(perturb(batch["obs"], key, thin, phantoms, width))["core"]
        spread = jnp.sum(jnp.var(clean, axis=0))
        return jnp.mean(jnp.sum(jnp.square(moved - clean), axis=-1)) / (spread + 1e-6)

    return init, loss

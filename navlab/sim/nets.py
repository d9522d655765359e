"""Networks of navlab's trainers as plain JAX init/apply pairs over parameter pytrees.

Observation layout (float32 [..., 75], the pinned envelope of docs/architecture.md §8):

    [0]      goal distance / (30 √2), clipped to [0, 1]
    [1]      heading to goal, in [-1, 1]
    [2:66]   64 LiDAR ranges / 10 m, beam i at angle 2πi/64 counter-clockwise from forward
    [66:75]  previous 3 commands (vx, vy, vyaw) × 3, most recent first, physical units

Command: (vx, vy, vyaw) with vx ∈ [0, 1.5] m/s, vy ∈ [-0.6, 0.6] m/s, vyaw ∈ [-1.2, 1.2] rad/s.

A network is described by a frozen :class:`NetworkSpec` and built with :func:`make_network`,
which returns a :class:`Network` of pure functions ``init(key) -> params`` and
``apply(params, obs, action=None) -> output``. Heads:

- ``"command"``: tanh rescaled to the command ranges, output [..., 3] (PIL control).
- ``"categorical"``: logits [..., 3, n_bins] over evenly spaced bins of each command range.
- ``"waypoints"``: tanh × ``waypoint_scale`` metres, output [..., n_waypoints, 2] (PIL trajectory).
- ``"gaussian"``: (mean [..., 3] in the unit box [-1, 1], log_std [3]) — IQL actor, PPO policy.
- ``"scalar"``: output [...] (values, Q-functions; pass ``action_input=True`` for Q(s, a)).

A plugin action head (``head = "<name>"`` in :data:`PLUGIN_HEADS`) replaces the MLP's last layer: it
reads the core's last hidden layer [..., 128] and returns a command [..., 3] (params under ``"head"``).
A plugin tracker head (``tracker_head`` in :data:`PLUGIN_TRACKER_HEADS`, waypoint networks only) is
applied after Pure Pursuit by :mod:`navlab.sim.train.trajectory`; its params live under ``"tracker"``.

Encoders: ``"mlp"`` feeds the 75 values straight to the MLP; ``"attention"`` is the LiDAR-attention
encoder (each beam a token with positional code i/64, 64-d embedding, multi-head self-attention, a
learned per-token sigmoid gate α, gated mean pool) fused with a goal branch (2 → 64 → 64) and a
command-history branch (9 → 64) into 192 features.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.errors import ConfigError

OBS_DIM = 75
N_BEAMS = 64
LIDAR_RANGE_M = 10.0
HISTORY_START, HISTORY_LEN = 2 + N_BEAMS, 3  # obs[66:75]: the previous 3 commands, most recent first
GOAL_DIST_SCALE_M = 30.0 * math.sqrt(2.0)
GOAL_SLICE = slice(0, 2)
LIDAR_SLICE = slice(2, 66)
HISTORY_SLICE = slice(66, 75)
CMD_DIM = 3
CMD_LOW = np.array([0.0, -0.6, -1.2], np.float32)
CMD_HIGH = np.array([1.5, 0.6, 1.2], np.float32)

Params = Any

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "swish": jax.nn.swish,
    "relu": jax.nn.relu,
    "tanh": jnp.tanh,
    "gelu": jax.nn.gelu,
}
ENCODERS = ("mlp", "attention")
#: Plugin encoders of this process: name -> (init(key, obs_dim) -> params, apply(params, obs [..., 75])
#: -> features [..., F]). The lab fills it in the job process from its component registry (see
#: navlab.lab.trainers.install_plugins); navlab.sim never imports the lab. Plain pairs, not flax
#: modules: flax is not a dependency, and a pair's params are a pytree the checkpoint saves as is.
PLUGIN_ENCODERS: dict[str, tuple[Callable, Callable]] = {}
HEADS = ("command", "categorical", "waypoints", "gaussian", "scalar")
#: Plugin action heads: name -> (init(key, core_dim) -> params, apply(params, core [..., 128]) -> command
#: [..., 3]), filled like PLUGIN_ENCODERS. The head replaces the MLP's last layer; callers clip to the box.
PLUGIN_HEADS: dict[str, tuple[Callable, Callable]] = {}
#: Plugin tracker heads (pil-trajectory): name -> (init(key, dims) -> params, apply(params, core [..., 128],
#: obs [..., 75], tracked [..., 3]) -> command [..., 3]); dims = {"core", "obs", "command"}. Filled likewise.
PLUGIN_TRACKER_HEADS: dict[str, tuple[Callable, Callable]] = {}
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


# --------------------------------------------------------------------------- command scaling


def unit_to_command(u: jax.Array) -> jax.Array:
    """Map [..., 3] values in [-1, 1] affinely onto the command box."""
    low, high = jnp.asarray(CMD_LOW), jnp.asarray(CMD_HIGH)
    return low + (u + 1.0) * 0.5 * (high - low)


def command_to_unit(cmd: jax.Array) -> jax.Array:
    """Map [..., 3] commands in physical units onto [-1, 1] (inverse of :func:`unit_to_command`)."""
    low, high = jnp.asarray(CMD_LOW), jnp.asarray(CMD_HIGH)
    return 2.0 * (cmd - low) / (high - low) - 1.0


def clip_command(cmd: jax.Array) -> jax.Array:
    """Clip [..., 3] commands into the command box."""
    return jnp.clip(cmd, jnp.asarray(CMD_LOW), jnp.asarray(CMD_HIGH))


def bin_centres(n_bins: int) -> jax.Array:
    """Bin centres [3, n_bins] of the categorical head, evenly spaced over each command range."""
    t = jnp.linspace(0.0, 1.0, n_bins)
    return jnp.asarray(CMD_LOW)[:, None] + t[None, :] * jnp.asarray(CMD_HIGH - CMD_LOW)[:, None]


def categorical_to_command(logits: jax.Array, mode: str = "mean") -> jax.Array:
    """Turn logits [..., 3, n_bins] into a command [..., 3]: ``"mean"`` (expectation) or ``"argmax"``."""
    centres = bin_centres(logits.shape[-1])
    if mode == "argmax":
        idx = jnp.argmax(logits, axis=-1)
        return jnp.take_along_axis(jnp.broadcast_to(centres, logits.shape), idx[..., None], -1)[..., 0]
    return jnp.sum(jax.nn.softmax(logits, axis=-1) * centres, axis=-1)


def command_to_bin(cmd: jax.Array, n_bins: int) -> jax.Array:
    """Index [..., 3] of the nearest categorical bin of each command component."""
    u = (cmd - jnp.asarray(CMD_LOW)) / jnp.asarray(CMD_HIGH - CMD_LOW)
    return jnp.clip(jnp.round(u * (n_bins - 1)), 0, n_bins - 1).astype(jnp.int32)


# --------------------------------------------------------------------------- building blocks


def dense_init(key: jax.Array, n_in: int, n_out: int, scale: float = 1.0) -> dict:
    """LeCun-normal weights [n_in, n_out] times ``scale``, zero bias [n_out]."""
    w = jax.random.normal(key, (n_in, n_out), jnp.float32) * (scale / math.sqrt(n_in))
    return {"w": w, "b": jnp.zeros((n_out,), jnp.float32)}


def dense_apply(p: dict, x: jax.Array) -> jax.Array:
    """x [..., n_in] @ w + b -> [..., n_out]."""
    return x @ p["w"] + p["b"]


def mlp_init(key: jax.Array, n_in: int, hidden: tuple[int, ...], n_out: int,
             final_scale: float = 1.0) -> list[dict]:
    """Layers of an MLP n_in -> hidden... -> n_out (the last layer scaled by ``final_scale``)."""
    sizes = (n_in, *hidden, n_out)
    keys = jax.random.split(key, len(sizes) - 1)
    layers = []
    for i, k in enumerate(keys):
        scale = final_scale if i == len(keys) - 1 else 1.0
        layers.append(dense_init(k, sizes[i], sizes[i + 1], scale))
    return layers


def mlp_apply(layers: list[dict], x: jax.Array, activation: Callable) -> jax.Array:
    """Apply an MLP: activation after every layer but the last. x [..., n_in] -> [..., n_out]."""
    for layer in layers[:-1]:
        x = activation(dense_apply(layer, x))
    return dense_apply(layers[-1], x)


# --------------------------------------------------------------------------- observation normaliser


def normalizer_fit(obs: jax.Array, min_std: float = 1e-2) -> dict:
    """Per-feature mean and std [75] of observations obs [N, 75] (std floored at ``min_std``)."""
    obs = jnp.asarray(obs, jnp.float32)
    mean = jnp.mean(obs, axis=0)
    std = jnp.maximum(jnp.std(obs, axis=0), min_std)
    return {"mean": mean, "std": std}


def normalizer_identity(dim: int = OBS_DIM) -> dict:
    """A normaliser that leaves observations unchanged (mean 0, std 1)."""
    return {"mean": jnp.zeros((dim,), jnp.float32), "std": jnp.ones((dim,), jnp.float32)}


def normalize(stats: dict, obs: jax.Array, clip: float = 10.0) -> jax.Array:
    """(obs - mean) / std, clipped to ±clip. obs [..., 75] -> [..., 75]."""
    return jnp.clip((obs - stats["mean"]) / stats["std"], -clip, clip)


# --------------------------------------------------------------------------- attention encoder


@dataclasses.dataclass(frozen=True)
class AttentionSpec:
    """LiDAR-attention encoder sizes (paper appendix B, PIL Trajectory Attention)."""

    embed_dim: int = 64
    num_heads: int = 4
    goal_dim: int = 64
    history_dim: int = 64

    @property
    def features(self) -> int:
        """Width of the fused feature vector (192 at the defaults)."""
        return self.embed_dim + self.goal_dim + self.history_dim


def attention_init(key: jax.Array, spec: AttentionSpec) -> dict:
    """Parameters of the LiDAR-attention encoder."""
    e = spec.embed_dim
    k = jax.random.split(key, 8)
    return {
        "embed": dense_init(k[0], 2, e),
        "q": dense_init(k[1], e, e),
        "k": dense_init(k[2], e, e),
        "v": dense_init(k[3], e, e),
        "o": dense_init(k[4], e, e),
        "gate": dense_init(k[5], e, 1),
        "goal": mlp_init(k[6], 2, (spec.goal_dim,), spec.goal_dim),
        "history": dense_init(k[7], 9, spec.history_dim),
    }


def attention_apply(p: dict, obs: jax.Array, spec: AttentionSpec) -> tuple[jax.Array, jax.Array]:
    """Encode obs [..., 75] into features [..., 192] and the per-beam gate α [..., 64] in [0, 1].

    Tokens t_i = W_e [r_i, i/64] (r_i the i-th LiDAR value); h = t + MHA(t) (4 heads, scaled
    dot-product); α_i = sigmoid(w_g · h_i + b_g); pooled = mean_i α_i h_i. The goal branch maps
    (distance, heading) 2 → 64 → 64, the history branch the 9 previous-command values 9 → 64.
    """
    batch = obs.shape[:-1]
    e, nh = spec.embed_dim, spec.num_heads
    dh = e // nh
    ranges = obs[..., LIDAR_SLICE]
    pos = jnp.broadcast_to(jnp.arange(N_BEAMS, dtype=jnp.float32) / N_BEAMS, ranges.shape)
    tokens = dense_apply(p["embed"], jnp.stack([ranges, pos], axis=-1))  # [..., 64, e]

    def heads(x):
        return x.reshape(*batch, N_BEAMS, nh, dh)

    q, k, v = (heads(dense_apply(p[n], tokens)) for n in ("q", "k", "v"))
    logits = jnp.einsum("...qhd,...khd->...hqk", q, k) / math.sqrt(dh)
    attn = jax.nn.softmax(logits, axis=-1)
    mixed = jnp.einsum("...hqk,...khd->...qhd", attn, v).reshape(*batch, N_BEAMS, e)
    h = tokens + dense_apply(p["o"], mixed)
    alpha = jax.nn.sigmoid(dense_apply(p["gate"], h))[..., 0]  # [..., 64]
    pooled = jnp.mean(alpha[..., None] * h, axis=-2)
    goal = jax.nn.swish(mlp_apply(p["goal"], obs[..., GOAL_SLICE], jax.nn.swish))
    hist = jax.nn.swish(dense_apply(p["history"], obs[..., HISTORY_SLICE]))
    return jnp.concatenate([pooled, goal, hist], axis=-1), alpha


# --------------------------------------------------------------------------- networks


@dataclasses.dataclass(frozen=True)
class NetworkSpec:
    """Everything that fixes a network's parameter shapes and its forward pass."""

    hidden: tuple[int, ...] = (512, 256, 128)
    activation: str = "swish"
    encoder: str = "mlp"
    head: str = "command"
    n_bins: int = 21
    n_waypoints: int = 10
    waypoint_scale: float = 5.0
    action_input: bool = False
    attention: AttentionSpec = AttentionSpec()
    obs_dim: int = OBS_DIM
    history: int = HISTORY_LEN
    tracker_head: str | None = None

    def validate(self) -> "NetworkSpec":
        """Raise :class:`ConfigError` on an unknown choice or a bad size; return self."""
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"activation {self.activation!r} is unknown; use one of {sorted(ACTIVATIONS)}")
        if self.encoder not in ENCODERS and self.encoder not in PLUGIN_ENCODERS:
            raise ConfigError(f"encoder {self.encoder!r} is unknown; use one of {list(ENCODERS) + sorted(PLUGIN_ENCODERS)}"
                              " (a plugin encoder must be registered in this process first)")
        if self.head not in HEADS and self.head not in PLUGIN_HEADS:
            raise ConfigError(f"head {self.head!r} is unknown; use one of {list(HEADS) + sorted(PLUGIN_HEADS)}"
                              " (a plugin head must be registered in this process first)")
        if self.head not in HEADS and self.action_input:
            raise ConfigError(f"plugin head {self.head!r} outputs a command; it cannot be a Q-network (action_input)")
        if self.tracker_head is not None:
            if self.head != "waypoints":
                raise ConfigError(f"tracker_head {self.tracker_head!r} runs after the waypoint tracker: it needs "
                                  f"head 'waypoints' (pil-trajectory), got {self.head!r}")
            if self.tracker_head not in PLUGIN_TRACKER_HEADS:
                raise ConfigError(f"tracker_head {self.tracker_head!r} is unknown; registered: "
                                  f"{sorted(PLUGIN_TRACKER_HEADS) or 'none'} (register it in the workspace's plugins/)")
        if not self.hidden or any(int(h) <= 0 for h in self.hidden):
            raise ConfigError(f"hidden sizes {self.hidden!r} must be a non-empty tuple of positive ints")
        if self.head == "categorical" and self.n_bins < 2:
            raise ConfigError(f"n_bins {self.n_bins} must be at least 2 for the categorical head")
        if self.head == "waypoints" and (self.n_waypoints < 1 or self.waypoint_scale <= 0):
            raise ConfigError(f"n_waypoints {self.n_waypoints} must be ≥ 1 and waypoint_scale "
                              f"{self.waypoint_scale} > 0")
        if not 0 <= self.history <= HISTORY_LEN or (self.history < HISTORY_LEN and self.obs_dim != OBS_DIM):
            raise ConfigError(f"history {self.history!r} must be in [0, {HISTORY_LEN}] previous commands "
                              f"(and < {HISTORY_LEN} only on the 75-value observation)")
        if self.encoder == "attention":
            if self.attention.embed_dim % self.attention.num_heads:
                raise ConfigError(f"attention embed_dim {self.attention.embed_dim} must be divisible "
                                  f"by num_heads {self.attention.num_heads}")
            if self.obs_dim != OBS_DIM:
                raise ConfigError(f"the attention encoder needs the 75-value observation, got obs_dim {self.obs_dim}")
        return self

    @property
    def out_dim(self) -> int:
        """Width of the MLP's last layer (a plugin head's command: the plugin is that layer)."""
        if self.head not in HEADS:
            return CMD_DIM
        return {"command": CMD_DIM, "categorical": CMD_DIM * self.n_bins,
                "waypoints": 2 * self.n_waypoints, "gaussian": CMD_DIM, "scalar": 1}[self.head]


class Network(NamedTuple):
    """A network's pure functions and the spec that built it.

    ``init(key) -> params``; ``apply(params, obs [..., 75], action [..., 3] | None) -> output``
    (shape by head, see the module docstring); ``apply_aux`` returns ``(output, aux)`` with
    ``aux["features"]`` (the encoder's output, what the core MLP reads), ``aux["core"]`` (the core MLP's
    last hidden layer, what the head reads) and ``aux["alpha"]`` [..., 64] for the attention encoder.
    """

    spec: NetworkSpec
    init: Callable[[jax.Array], Params]
    apply: Callable[..., Any]
    apply_aux: Callable[..., tuple[Any, dict]]


def make_network(spec: NetworkSpec) -> Network:
    """Build the init/apply pair of the network described by ``spec`` (validated first)."""
    spec.validate()
    act = ACTIVATIONS[spec.activation]
    plugin = PLUGIN_ENCODERS.get(spec.encoder) if spec.encoder not in ENCODERS else None
    if plugin is not None:
        feat_dim = plugin_feature_dim(spec.encoder, *plugin, spec.obs_dim)
    else:
        feat_dim = spec.attention.features if spec.encoder == "attention" else spec.obs_dim
    in_dim = feat_dim + (CMD_DIM if spec.action_input else 0)
    final_scale = 0.01 if spec.head in ("gaussian", "categorical") else 1.0
    core_dim = int(spec.hidden[-1])
    head = PLUGIN_HEADS.get(spec.head) if spec.head not in HEADS else None
    if head is not None:
        check_head_plugin(spec.head, *head, core_dim)
    tracker = PLUGIN_TRACKER_HEADS[spec.tracker_head] if spec.tracker_head else None
    if tracker is not None:
        check_tracker_plugin(spec.tracker_head, *tracker, core_dim, spec.obs_dim)

    def init(key: jax.Array) -> Params:
        k_enc, k_mlp = jax.random.split(key)
        if head is None:
            params = {"mlp": mlp_init(k_mlp, in_dim, tuple(spec.hidden), spec.out_dim, final_scale)}
        else:  # the plugin is the last layer: every MLP layer is a hidden one (activated), params["head"] the rest
            params = {"mlp": mlp_init(k_mlp, in_dim, tuple(spec.hidden[:-1]), core_dim)}
            params["head"] = head[0](jax.random.fold_in(key, 1), core_dim)
        if tracker is not None:  # fold_in: the network's own init stays that of the same card without the head
            params["tracker"] = tracker[0](jax.random.fold_in(key, 2), tracker_dims(core_dim, spec.obs_dim))
        if spec.encoder == "attention":
            params["encoder"] = attention_init(k_enc, spec.attention)
        elif plugin is not None:  # the encoder's params live in the network's, so checkpoints carry them
            params["encoder"] = plugin[0](k_enc, spec.obs_dim)
        if spec.head == "gaussian":
            params["log_std"] = jnp.zeros((CMD_DIM,), jnp.float32)
        return params

    # the network reads only the `history` most recent commands: older ones enter as zeros (the
    # normalised mean), so the observation stays 75 values and checkpoints keep their shapes
    keep = np.ones(spec.obs_dim, np.float32)
    keep[HISTORY_START + CMD_DIM * spec.history:HISTORY_START + CMD_DIM * HISTORY_LEN] = 0.0

    def apply_aux(params: Params, obs: jax.Array, action: jax.Array | None = None):
        aux: dict = {}
        if spec.history < HISTORY_LEN:
            obs = obs * keep
        if spec.encoder == "attention":
            x, aux["alpha"] = attention_apply(params["encoder"], obs, spec.attention)
        elif plugin is not None:
            x = plugin[1](params["encoder"], obs)
        else:
            x = obs
        if spec.action_input:
            if action is None:
                raise ConfigError("this network takes an action input (action_input=True); pass action [..., 3]")
            x = jnp.concatenate([x, command_to_unit(action)], axis=-1)
        aux["features"] = x  # what the core MLP reads (the encoder's output): auxiliary losses may use it
        for layer in params["mlp"] if head is not None else params["mlp"][:-1]:
            x = act(dense_apply(layer, x))
        aux["core"] = x  # the core MLP's last hidden layer [..., 128]: the input of every head
        if head is not None:
            return head[1](params["head"], x), aux
        y = dense_apply(params["mlp"][-1], x)
        if spec.head == "command":
            out = unit_to_command(jnp.tanh(y))
        elif spec.head == "categorical":
            out = y.reshape(*y.shape[:-1], CMD_DIM, spec.n_bins)
        elif spec.head == "waypoints":
            out = (spec.waypoint_scale * jnp.tanh(y)).reshape(*y.shape[:-1], spec.n_waypoints, 2)
        elif spec.head == "gaussian":
            out = (jnp.tanh(y), jnp.clip(params["log_std"], LOG_STD_MIN, LOG_STD_MAX))
        else:
            out = y[..., 0]
        return out, aux

    def apply(params: Params, obs: jax.Array, action: jax.Array | None = None):
        return apply_aux(params, obs, action)[0]

    return Network(spec=spec, init=init, apply=apply, apply_aux=apply_aux)


def plugin_feature_dim(name: str, init: Callable, apply: Callable, obs_dim: int = OBS_DIM) -> int:
    """Feature width F of a plugin encoder, found by running it on an abstract observation [2, obs_dim]
    (``jax.eval_shape``: no compute); a wrong shape is a :class:`ConfigError` naming the plugin."""
    try:
        params = jax.eval_shape(lambda k: init(k, obs_dim), jax.ShapeDtypeStruct((2,), jnp.uint32))
        out = jax.eval_shape(apply, params, jax.ShapeDtypeStruct((2, obs_dim), jnp.float32))
    except Exception as exc:
        raise ConfigError(f"encoder plugin {name!r} failed on an abstract observation [2, {obs_dim}]: "
                          f"{type(exc).__name__}: {exc}") from None
    shape = getattr(out, "shape", None)
    if shape is None or len(shape) != 2 or shape[0] != 2 or shape[1] < 1:
        raise ConfigError(f"encoder plugin {name!r} returned {shape if shape is not None else type(out).__name__} "
                          f"for obs [2, {obs_dim}]; expected features [2, F] (one array, F ≥ 1)")
    return int(shape[1])


def tracker_dims(core_dim: int = 128, obs_dim: int = OBS_DIM) -> dict[str, int]:
    """The ``dims`` a tracker head's init gets: widths of the core, the observation and the command."""
    return {"core": core_dim, "obs": obs_dim, "command": CMD_DIM}


def _abstract_command(what: str, init: Callable, apply: Callable, init_arg: Any, inputs: dict[str, int]) -> None:
    """Run a head on abstract inputs [2, width] (``jax.eval_shape``, no compute); anything but a command
    [2, 3] is a :class:`ConfigError` naming the plugin, what it returned and what was expected."""
    shown = ", ".join(f"{k} [2, {w}]" for k, w in inputs.items())
    try:
        params = jax.eval_shape(lambda k: init(k, init_arg), jax.ShapeDtypeStruct((2,), jnp.uint32))
        out = jax.eval_shape(apply, params, *(jax.ShapeDtypeStruct((2, w), jnp.float32) for w in inputs.values()))
    except Exception as exc:
        raise ConfigError(f"{what} failed on abstract inputs {shown}: {type(exc).__name__}: {exc}") from None
    shape = getattr(out, "shape", None)
    if shape != (2, CMD_DIM):
        raise ConfigError(f"{what} returned {shape if shape is not None else type(out).__name__} for {shown}; "
                          f"expected a command [2, {CMD_DIM}] (vx, vy, vyaw; one array)")


def check_head_plugin(name: str, init: Callable, apply: Callable, core_dim: int = 128) -> None:
    """A plugin action head maps core [B, core_dim] to a command [B, 3] (:class:`ConfigError` if not)."""
    _abstract_command(f"action head plugin {name!r}", init, apply, core_dim, {"core": core_dim})


def check_tracker_plugin(name: str, init: Callable, apply: Callable, core_dim: int = 128,
                         obs_dim: int = OBS_DIM) -> None:
    """A plugin tracker head maps (core [B, 128], obs [B, 75], tracked [B, 3]) to a command [B, 3]."""
    _abstract_command(f"tracker head plugin {name!r}", init, apply, tracker_dims(core_dim, obs_dim),
                      {"core": core_dim, "obs": obs_dim, "tracked": CMD_DIM})


def param_count(params: Params) -> int:
    """Number of scalars in a parameter pytree."""
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(params)))


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, x: jax.Array) -> jax.Array:
    """Log density [...] of x [..., d] under a diagonal Gaussian (mean [..., d], log_std [d])."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian with log_std [..., d] (summed over d)."""
    return jnp.sum(log_std + 0.5 * math.log(2 * math.pi * math.e), axis=-1)

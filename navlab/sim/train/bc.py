"""PIL control: behaviour cloning of the expert's velocity commands (paper §3.3, appendix B).

Loss E‖π(o) − a*‖² (or cross-entropy over bins with the categorical head); MLP (512, 256, 128),
Swish, tanh scaled to the command ranges; Adam lr 1e-3 with 3000 warmup steps and cosine decay;
batch 512; 600k steps; early stopping with patience 20 held-out evaluations.

Dataset keys: ``obs`` [N, 75], ``action`` [N, 3] (physical units).

A plugin action head (``network.head`` in :data:`navlab.sim.nets.PLUGIN_HEADS`) has the command head's
loss on its own output (unclipped, so it has a gradient outside the box); the policy clips it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from navlab.sim.auxiliary import AuxTerm
from navlab.sim.losses import categorical_bc_loss
from navlab.sim.nets import NetworkSpec, categorical_to_command, clip_command, make_network, normalize
from navlab.sim.train.common import LoopConfig, Trainer, make_pure_train
from navlab.sim.errors import ConfigError
from navlab.sim.train.supervised import default_loop, make_supervised_trainer

KIND = "bc"


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """PIL-control hyperparameters (defaults: paper appendix B, table "PIL Control")."""

    network: NetworkSpec = NetworkSpec(hidden=(512, 256, 128), activation="swish", head="command")
    learning_rate: float = 1e-3
    warmup_steps: int = 3_000
    min_lr_ratio: float = 0.0
    grad_clip: float | None = None
    batch_size: int = 512
    loop: LoopConfig = default_loop()
    val_fraction: float = 0.05
    eval_max_rows: int = 65_536
    eval_batch: int = 8_192
    normalize_obs: bool = True
    categorical_mode: str = "mean"
    auxiliary: tuple[AuxTerm, ...] = ()  # plugin auxiliary losses (navlab.sim.auxiliary), trained beside the policy


def default_config() -> BCConfig:
    """The paper's PIL-control configuration (a fresh frozen object; derive with dataclasses.replace)."""
    return BCConfig()


def make_policy_fn(spec: NetworkSpec, categorical_mode: str = "mean") -> Callable[[Any, jax.Array], jax.Array]:
    """policy_fn(params, obs [B, 75]) -> command [B, 3] for params {"net", "obs_norm"} of a BC state."""
    net = make_network(spec)

    def policy_fn(params, obs):
        out = net.apply(params["net"], normalize(params["obs_norm"], obs))
        if spec.head == "categorical":
            out = categorical_to_command(out, categorical_mode)
        return clip_command(out)

    return policy_fn


def _row_loss(spec: NetworkSpec):
    if spec.head == "categorical":
        return lambda logits, target: jax.vmap(lambda l, t: categorical_bc_loss(l[None], t[None]))(logits, target)
    return lambda pred, target: jnp.sum(jnp.square(pred - target), axis=-1)


def make_trainer(config: BCConfig, data) -> Trainer:
    """A :class:`Trainer` for PIL control on ``data`` ({"obs" [N, 75], "action" [N, 3]})."""
    if config.network.head in ("waypoints", "gaussian", "scalar"):
        raise ConfigError(f"BC needs network.head 'command', 'categorical' or a plugin action head, got "
                          f"{config.network.head!r}")
    if config.categorical_mode not in ("mean", "argmax"):
        raise ConfigError(f"categorical_mode {config.categorical_mode!r} must be 'mean' or 'argmax'")
    return make_supervised_trainer(KIND, config, data, target_key="action", target_shape=(3,),
                                   spec=config.network, row_loss=_row_loss(config.network),
                                   policy_fn=make_policy_fn(config.network, config.categorical_mode))


def make_train(config: BCConfig, data):
    """PureJaxRL-style ``train(key) -> (TrainingState, metrics)``: the whole run in one jitted call."""
    return make_pure_train(make_trainer(config, data))

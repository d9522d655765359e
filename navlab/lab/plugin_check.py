"""Shape check of a workspace's plugin encoders, reward terms and auxiliary modules, by running them, in the jail.

`problems(workspace, lab)` starts ``python -m navlab.lab.plugin_check <workspace>`` jailed (like the
import check, navlab.lab.processes.run_python_check): the child loads the plugins, runs each encoder
on an abstract 75-value observation (``jax.eval_shape``) and on a concrete one (for NaN), and each
reward term on abstract then concrete step quantities, and each auxiliary module's init and loss on
an abstract then a concrete minibatch through the card's policy network; it fails with one line naming the plugin,
what it returned and what was expected. The calling (server) process never imports plugin code or JAX.
"""

from __future__ import annotations

import sys
from pathlib import Path

BATCH = 4


def problems(workspace: Path, lab: Path) -> list[str]:
    """What is wrong with the workspace's plugin encoders / reward terms (empty when all are right)."""
    from navlab.lab.processes import run_python_check
    from navlab.lab.sandbox import JailError

    from navlab.lab.components import declared

    # no plugin registers an encoder or reward term (read statically): nothing to run, no JAX start-up
    if not any(kind in ("encoder", "reward_term", "auxiliary") for kind, _ in declared(workspace)):
        return []
    code = "import runpy; runpy.run_module('navlab.lab.plugin_check', run_name='__main__')"
    try:
        problem = run_python_check(code, str(workspace), lab=lab, readable=[workspace], timeout_s=120.0,
                                   failure="failed the shape check: ")
    except JailError as exc:
        problem = f"plugins were not shape-checked: {exc}"
    return [problem] if problem else []


def check_loaded(exp=None) -> list[str]:
    """Check every plugin encoder, reward term and auxiliary module registered in this process (run in
    the jail); `exp`, the card's configuration when there is one, gives the auxiliaries' params."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.lab import trainers
    from navlab.sim import nets
    from navlab.sim.errors import ConfigError
    from navlab.sim.step_quantities import STEP_QUANTITIES
    from navlab.sim.train import ppo

    trainers.install_plugins()  # encoders and terms; each auxiliary is built (and may fail) in its own check
    found = []
    for name, (init, apply) in sorted(nets.PLUGIN_ENCODERS.items()):
        try:
            nets.plugin_feature_dim(name, init, apply)
            out = apply(init(jax.random.PRNGKey(0), nets.OBS_DIM), jnp.full((BATCH, nets.OBS_DIM), 0.5))
            if not np.all(np.isfinite(np.asarray(out))):
                found.append(f"encoder plugin {name!r} returned non-finite features (NaN/inf) for obs [4, 75] "
                             "of 0.5; expected finite values")
        except ConfigError as exc:
            found.append(str(exc))
        except Exception as exc:
            found.append(f"encoder plugin {name!r} raised on obs [4, 75]: {type(exc).__name__}: {exc}")
    shapes = {k: (BATCH, int(v[4:v.index("]")])) if v.startswith("[B, ") else (BATCH,)
              for k, v in STEP_QUANTITIES.items()}
    abstract = {k: jax.ShapeDtypeStruct(s, jnp.float32) for k, s in shapes.items()}
    concrete = {k: jnp.full(s, 0.5, jnp.float32) for k, s in shapes.items()}
    for name, term in sorted(ppo.PLUGIN_REWARD_TERMS.items()):
        try:
            out = jax.eval_shape(term, abstract)
            if getattr(out, "shape", None) != (BATCH,):
                found.append(f"reward term plugin {name!r} returned {getattr(out, 'shape', type(out).__name__)} "
                             f"for a step of {BATCH} envs; expected one scalar per env, shape ({BATCH},)")
                continue
            if not np.all(np.isfinite(np.asarray(term(concrete)))):
                found.append(f"reward term plugin {name!r} returned NaN/inf on a step whose quantities are all 0.5; "
                             "expected finite values")
        except Exception as exc:
            found.append(f"reward term plugin {name!r} raised on a step of {BATCH} envs: {type(exc).__name__}: {exc}")
    return found + check_auxiliary(exp)


# the targets of a supervised minibatch beside "obs", by paradigm (what an auxiliary loss may read)
AUX_TARGETS = {"pil-control": {"action": (3,)}, "dagger": {"action": (3,)}, "pil-trajectory": {"waypoints": (10, 2)}}


def check_auxiliary(exp=None) -> list[str]:
    """Each plugin auxiliary module, built with the card's params for it (else its defaults): init and
    loss on an abstract minibatch of 4 through the card's policy network (a scalar loss), then on a
    concrete one (a finite loss and finite gradients for its params and the network's)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.lab import components, trainers
    from navlab.sim import auxiliary, nets

    found = []
    given = {a.name: a.params for a in exp.network.auxiliary} if exp is not None else {}
    spec = nets.NetworkSpec(hidden=tuple(exp.network.hidden), encoder=exp.network.encoder) if exp else nets.NetworkSpec()
    targets = AUX_TARGETS.get(exp.paradigm if exp is not None else "", {})
    for info in components.listing("auxiliary"):
        if info.source == "navlab":
            continue
        name, params = info.name, given.get(info.name, {})
        what = f"auxiliary plugin {name!r}"
        try:
            init, loss = trainers.auxiliary_pair(name, params)
            net = nets.make_network(spec)
            dims = auxiliary.network_dims(net)
            shapes = {"obs": (BATCH, nets.OBS_DIM), **{k: (BATCH, *s) for k, s in targets.items()}}
            key = jax.ShapeDtypeStruct((2,), jnp.uint32)
            net_params = jax.eval_shape(net.init, key)
            aux_params = jax.eval_shape(lambda k: init(k, dict(dims)), key)

            def value(ap, np_, batch, k):
                return loss(ap, batch, lambda o: net.apply_aux(np_, o)[1], k)

            out = jax.eval_shape(value, aux_params, net_params,
                                 {k: jax.ShapeDtypeStruct(s, jnp.float32) for k, s in shapes.items()}, key)
            if getattr(out, "shape", None) != ():
                found.append(f"{what} returned {getattr(out, 'shape', type(out).__name__)} for a minibatch of "
                             f"{BATCH} (dims {dims}); expected one scalar loss, shape ()")
                continue
            k0 = jax.random.PRNGKey(0)
            batch = {k: jax.random.normal(jax.random.fold_in(k0, i), s) for i, (k, s) in enumerate(shapes.items())}
            concrete = (init(k0, dict(dims)), net.init(k0))
            v, grads = jax.value_and_grad(value, argnums=(0, 1))(*concrete, batch, k0)
            if not (np.isfinite(float(v)) and all(np.all(np.isfinite(np.asarray(g)))
                                                  for g in jax.tree_util.tree_leaves(grads))):
                found.append(f"{what} gave a non-finite loss ({float(v)}) or gradients on a minibatch of {BATCH} "
                             "normal observations; expected finite values")
        except Exception as exc:
            found.append(f"{what} raised on a minibatch of {BATCH} (params {params}): {type(exc).__name__}: {exc}")
    return found


def workspace_config(workspace: Path):
    """The workspace's configuration (its config.toml), or None when it has none."""
    from navlab.lab.workspace import CONFIG, load_config_text

    path = workspace / CONFIG
    return load_config_text(path.read_text(encoding="utf-8"), str(path)) if path.is_file() else None


if __name__ == "__main__":
    from navlab.lab import components

    components.load_plugins(Path(sys.argv[1]), "check")
    found = check_loaded(workspace_config(Path(sys.argv[1])))
    if found:
        sys.stderr.write("; ".join(found) + "\n")
        sys.exit(1)

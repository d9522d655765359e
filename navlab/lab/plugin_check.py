"""Shape check of a workspace's plugins (encoders, heads, reward terms, filters, expert layers, data
transforms), by running them, inside the jail.

`problems(workspace, lab)` starts ``python -m navlab.lab.plugin_check <workspace>`` jailed (like the
import check, navlab.lab.processes.run_python_check): the child loads the plugins, runs each encoder
on an abstract 75-value observation (``jax.eval_shape``) and on a concrete one (for NaN), and each
reward term on abstract then concrete step quantities, each expert layer the card's dataset names (with
its params) on abstract then concrete expert quantities of one env, and each data transform it names
on a small synthetic dataset, and each filter (its factory's defaults) on one observation and command;
it fails with one line naming the plugin,
what it returned and what was expected. The calling (server) process never imports plugin code or JAX.
"""

from __future__ import annotations

import sys
from pathlib import Path

BATCH = 4
#: Kinds whose plugins this check runs (the others are only named by the envelope).
CHECKED_KINDS = ("encoder", "reward_term", "action_head", "tracker_head", "filter", "expert_layer",
                 "data_transform")


def problems(workspace: Path, lab: Path) -> list[str]:
    """What is wrong with the workspace's plugin encoders / reward terms (empty when all are right)."""
    from navlab.lab.processes import run_python_check
    from navlab.lab.sandbox import JailError

    from navlab.lab.components import declared

    # no plugin registers a kind this check runs (read statically): nothing to run, no JAX start-up
    if not any(kind in CHECKED_KINDS for kind, _ in declared(workspace)):
        return []
    code = "import runpy; runpy.run_module('navlab.lab.plugin_check', run_name='__main__')"
    try:
        problem = run_python_check(code, str(workspace), lab=lab, readable=[workspace], timeout_s=120.0,
                                   failure="failed the shape check: ")
    except JailError as exc:
        problem = f"plugins were not shape-checked: {exc}"
    return [problem] if problem else []


def check_loaded() -> list[str]:
    """Check every plugin encoder, head and reward term registered in this process (run in the jail)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.lab import trainers
    from navlab.sim.step_quantities import STEP_QUANTITIES
    from navlab.sim.train import ppo

    trainers.install_plugins()
    found = _check_networks()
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
    found += check_filters()
    return found


def check_filters() -> list[str]:
    """Each plugin filter, built with its factory's defaults, maps obs [75] and command [3] to a finite
    command [3] (abstract, then concrete: obs of 0.5, command (0.5, 0, 0))."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.lab import components
    from navlab.sim import nets

    found = []
    obs, cmd = jnp.full((nets.OBS_DIM,), 0.5), jnp.asarray([0.5, 0.0, 0.0])
    for info in components.listing("filter"):
        if info.source == "navlab":
            continue
        name = info.name
        try:
            filt = components.get("filter", name).factory()
            out = jax.eval_shape(filt, obs, cmd) if callable(filt) else filt
            if getattr(out, "shape", None) != (3,) or not jnp.issubdtype(out.dtype, jnp.floating):
                found.append(f"filter plugin {name!r} returned {getattr(out, 'shape', type(out).__name__)} for "
                             "obs [75] and command [3]; expected a float command, shape (3,) (its factory returns "
                             "filt(obs, command))")
            elif not np.all(np.isfinite(np.asarray(filt(obs, cmd)))):
                found.append(f"filter plugin {name!r} returned NaN/inf for obs [75] of 0.5 and command (0.5, 0, 0); "
                             "expected finite values")
        except Exception as exc:
            found.append(f"filter plugin {name!r} raised on obs [75] and command [3]: {type(exc).__name__}: {exc}")
    return found


def check_demonstrations(config) -> list[str]:
    """Run the expert layers and data transforms a card's dataset names, with its params (in the jail)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.lab.trainers import install_plugins, plugin_refs
    from navlab.sim import datasets, expert
    from navlab.sim.errors import NavlabError
    from navlab.sim.expert_quantities import EXPERT_QUANTITIES
    from navlab.sim.plugin_tables import instantiate

    install_plugins()
    found = []
    trees = 8  # M of the [M, 2] quantities
    shapes = {k: tuple(trees if d.strip() == "M" else int(d) for d in v[1:v.index("]")].split(",") if d.strip())
              for k, v in EXPERT_QUANTITIES.items()}
    abstract = {k: jax.ShapeDtypeStruct(s, jnp.float32) for k, s in shapes.items()}
    concrete = {k: jnp.full(s, 0.5, jnp.float32) for k, s in shapes.items()}
    for name, params in plugin_refs(config.dataset.expert_layers):
        what = f"expert layer plugin {name!r} (params {params})"
        try:
            [layer] = expert.resolve_layers([(name, params)])
            out = jax.eval_shape(layer, abstract, jax.ShapeDtypeStruct((3,), jnp.float32))
            if getattr(out, "shape", None) != (3,):
                found.append(f"{what} returned {getattr(out, 'shape', type(out).__name__)} for one env's quantities "
                             "and command [3]; expected a command of shape (3,)")
            elif not np.all(np.isfinite(np.asarray(jax.jit(layer)(concrete, jnp.asarray([0.5, 0.0, 0.5]))))):
                found.append(f"{what} returned NaN/inf for quantities all 0.5 and command [0.5, 0, 0.5]; expected "
                             "finite values")
        except NavlabError as exc:
            found.append(str(exc))
        except Exception as exc:
            found.append(f"{what} raised on one env's quantities: {type(exc).__name__}: {exc}")
    rng = np.random.default_rng(0)
    n = 64
    rows = {k: rng.uniform(0, 1, (n, *shape)).astype(dtype) for k, (dtype, shape) in datasets.ROWS.items()}
    rows |= {"episode": np.repeat(np.arange(2), n // 2).astype(np.int64), "t": np.tile(np.arange(n // 2), 2).astype(np.int32),
             "done": np.tile(np.arange(n // 2) == n // 2 - 1, 2)}
    for name, params in plugin_refs(config.dataset.transforms):
        try:
            transform = instantiate(datasets.PLUGIN_DATA_TRANSFORMS, "data_transform", name, params,
                                    "transform(arrays, rng) -> arrays")
            out = transform({k: v.copy() for k, v in rows.items()}, rng)
            datasets.check_transformed(rows, out, name, rows=False)
        except NavlabError as exc:
            found.append(f"{exc} (on a synthetic dataset of {n} rows)")
        except Exception as exc:
            found.append(f"data transform plugin {name!r} (params {params}) raised on a synthetic dataset of {n} "
                         f"rows: {type(exc).__name__}: {exc}")
    return found


def _check_networks() -> list[str]:
    """Encoders on obs [4, 75]; action heads on core [4, 128]; tracker heads on (core, obs, tracked [4, 3]):
    abstract shapes first (nets' own checks, as make_network runs them), then values of 0.5 (a tracked
    command inside the box) for NaN."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.sim import nets
    from navlab.sim.errors import ConfigError

    core_dim = 128  # the pinned core's last hidden layer
    core, obs = jnp.full((BATCH, core_dim), 0.5), jnp.full((BATCH, nets.OBS_DIM), 0.5)
    tracked = jnp.broadcast_to(jnp.asarray([0.5, 0.0, 0.2]), (BATCH, nets.CMD_DIM))
    plugins = [("encoder", "features", nets.PLUGIN_ENCODERS, nets.plugin_feature_dim, nets.OBS_DIM, (obs,),
                "obs [4, 75]"),
               ("action head", "commands", nets.PLUGIN_HEADS, nets.check_head_plugin, core_dim, (core,),
                "core [4, 128]"),
               ("tracker head", "commands", nets.PLUGIN_TRACKER_HEADS, nets.check_tracker_plugin,
                nets.tracker_dims(core_dim), (core, obs, tracked), "core [4, 128], obs [4, 75], tracked [4, 3]")]
    found = []
    for what, returns, table, check, init_arg, inputs, shown in plugins:
        for name, (init, apply) in sorted(table.items()):
            try:
                check(name, init, apply)
                out = apply(init(jax.random.PRNGKey(0), init_arg), *inputs)
                if not np.all(np.isfinite(np.asarray(out))):
                    found.append(f"{what} plugin {name!r} returned non-finite {returns} (NaN/inf) for {shown} "
                                 "of 0.5; expected finite values")
            except ConfigError as exc:
                found.append(str(exc))
            except Exception as exc:
                found.append(f"{what} plugin {name!r} raised on {shown}: {type(exc).__name__}: {exc}")
    return found


if __name__ == "__main__":
    from navlab.lab import components
    from navlab.lab.workspace import CONFIG, load_config_text

    workspace = Path(sys.argv[1])
    components.load_plugins(workspace, "check")
    found = check_loaded()
    if (workspace / CONFIG).is_file():
        found += check_demonstrations(load_config_text((workspace / CONFIG).read_text(encoding="utf-8"), CONFIG))
    if found:
        sys.stderr.write("; ".join(found) + "\n")
        sys.exit(1)

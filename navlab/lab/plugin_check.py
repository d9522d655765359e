"""Shape check of a workspace's plugin encoders, reward terms and filters, by running them, inside the jail.

`problems(workspace, lab)` starts ``python -m navlab.lab.plugin_check <workspace>`` jailed (like the
import check, navlab.lab.processes.run_python_check): the child loads the plugins, runs each encoder
on an abstract 75-value observation (``jax.eval_shape``) and on a concrete one (for NaN), and each
reward term on abstract then concrete step quantities; it fails with one line naming the plugin,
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
    if not any(kind in ("encoder", "reward_term", "filter") for kind, _ in declared(workspace)):
        return []
    code = "import runpy; runpy.run_module('navlab.lab.plugin_check', run_name='__main__')"
    try:
        problem = run_python_check(code, str(workspace), lab=lab, readable=[workspace], timeout_s=120.0,
                                   failure="failed the shape check: ")
    except JailError as exc:
        problem = f"plugins were not shape-checked: {exc}"
    return [problem] if problem else []


def check_loaded() -> list[str]:
    """Check every plugin encoder and reward term registered in this process (run in the jail)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from navlab.lab import trainers
    from navlab.sim import nets
    from navlab.sim.errors import ConfigError
    from navlab.sim.step_quantities import STEP_QUANTITIES
    from navlab.sim.train import ppo

    trainers.install_plugins()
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


if __name__ == "__main__":
    from navlab.lab import components

    components.load_plugins(Path(sys.argv[1]), "check")
    found = check_loaded()
    if found:
        sys.stderr.write("; ".join(found) + "\n")
        sys.exit(1)

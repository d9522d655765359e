"""A plugin card's policy, evaluated without its plugin code in the evaluation process.

Loading plugins into the evaluate job would let plugin code patch the evaluation in memory. Instead,
for a card whose policy needs plugins (its workspace has ``plugins/*.py``, or its configuration names
a component that is not built in), the evaluate job starts a CHILD process
(``python -m navlab.lab.policy_export <dir>``, inside the job's own jail) that loads the plugins,
builds the whole policy (network and filters, `navlab.lab.trainers.load_policy`) and writes it, with
its params baked in, as a ``jax.export`` artefact: obs [b, 75] -> command [b, 3], ``b`` symbolic.
The evaluate process then only deserialises that artefact (`load_exported`) and hands the sweep a
``policy_fn(params, obs [75])`` whose vmap rule (``jax.custom_batching.custom_vmap``; an exported
call has no batching rule of its own) runs the exported function on the whole batch. The artefact's
sha256 goes into the results' provenance beside the checkpoint's.

A host callback (``jax.pure_callback``, ``io_callback``, ``jax.debug.callback``/``print``) would run
plugin Python during the evaluation, so it is refused at export with a message saying so.
Plain cards (no plugins) keep the in-process path of `navlab.lab.pipeline.evaluate`.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from navlab.sim.errors import NavlabError

ARTEFACT = "policy.jaxexport"
REQUEST = "request.json"
ANSWER = "answer.json"
OBS_DIM, COMMAND_DIM = 75, 3
#: Primitives that run Python on the host (matched as substrings of the primitive's name).
CALLBACK_PRIMITIVES = ("callback", "debug_print")
CALLBACK_REFUSED = ("the policy calls back into Python on the host ({found}: jax.pure_callback, io_callback or "
                    "jax.debug.callback/print in a plugin); an evaluated policy must be pure JAX, so the evaluation "
                    "never runs plugin code. Remove the callback from the plugin and launch again")


class PolicyExportError(NavlabError):
    """A plugin policy that cannot be exported (a host callback, a wrong shape, a plugin that fails)."""


def needs_export(exp, workspace: str | Path | None) -> bool:
    """True when the policy of `exp` needs plugin code: the workspace has plugins, or `exp` names a
    component that is not built in (this process loads no plugins, so the registry holds built-ins only)."""
    from navlab.lab import components

    if workspace and any((Path(workspace) / "plugins").glob("*.py")):
        return True
    wanted = [("encoder", exp.network.encoder), ("action_head", exp.network.head)]
    return not all(components.known(kind, name) for kind, name in wanted + [("filter", f.name) for f in exp.filters])


# -- the child: plugins loaded, the policy built and exported -------------------------------------------

def _callbacks_in(jaxpr) -> set[str]:
    """Names of host-callback primitives anywhere in a (closed) jaxpr, sub-jaxprs included."""
    from jax.extend import core

    found: set[str] = set()
    for eqn in jaxpr.eqns:
        if any(c in eqn.primitive.name for c in CALLBACK_PRIMITIVES):
            found.add(eqn.primitive.name)
        for value in eqn.params.values():
            for sub in value if isinstance(value, (list, tuple)) else [value]:
                inner = getattr(sub, "jaxpr", sub)
                if isinstance(inner, core.Jaxpr):
                    found |= _callbacks_in(inner)
    return found


def export_policy(policy_fn, params) -> bytes:
    """The serialised ``jax.export`` of obs [b, 75] -> vmap(policy_fn(params, ·)) [b, 3], params baked in."""
    import jax
    import jax.numpy as jnp
    from jax import export

    batched = jax.jit(lambda obs: jax.vmap(lambda o: policy_fn(params, o))(obs))
    (b,) = export.symbolic_shape("b")
    spec = jax.ShapeDtypeStruct((b, OBS_DIM), jnp.float32)
    try:  # a concrete batch here: callbacks do not trace on a symbolic one, and must be named, not obscured
        closed = jax.make_jaxpr(batched)(jax.ShapeDtypeStruct((2, OBS_DIM), jnp.float32))
    except Exception as exc:
        if "callback" in str(exc):  # a pure_callback without a vmap method fails to trace under vmap
            raise PolicyExportError(CALLBACK_REFUSED.format(found="pure_callback")) from None
        raise PolicyExportError(f"the policy (network and filters, plugins loaded) cannot be traced on obs [2, 75]: "
                                f"{type(exc).__name__}: {exc}") from None
    callbacks = _callbacks_in(closed.jaxpr)
    if callbacks:
        raise PolicyExportError(CALLBACK_REFUSED.format(found=", ".join(sorted(callbacks))))
    out = closed.out_avals
    if len(out) != 1 or tuple(out[0].shape) != (2, COMMAND_DIM):
        raise PolicyExportError(f"the policy maps obs [b, 75] to {[str(a) for a in out]}; expected one command "
                                "[b, 3] (float32)")
    try:
        return bytes(export.export(batched)(spec).serialize())
    except Exception as exc:  # e.g. a callback XLA cannot serialise ("std::bad_cast")
        raise PolicyExportError(f"the policy could not be exported ({type(exc).__name__}: {exc}); a plugin may use "
                                "a host callback or an operation jax.export cannot serialise; use pure JAX") from None


def _child_main(folder: Path) -> int:
    """Read the request, load the workspace's plugins, build and export the policy, write the answer."""
    from navlab.lab import components
    from navlab.lab.trainers import load_policy
    from navlab.lab.workspace import ExperimentConfig

    request = json.loads((folder / REQUEST).read_text())
    try:
        if request.get("workspace"):
            components.load_plugins(Path(request["workspace"]), request.get("label") or "workspace")
        exp = ExperimentConfig.model_validate(request["config"])
        policy_fn, params, checkpoint_hash = load_policy(exp, request["checkpoint"])
        data = export_policy(policy_fn, params)
    except NavlabError as exc:
        (folder / ANSWER).write_text(json.dumps({"error": str(exc)}))
        return 1
    (folder / ARTEFACT).write_bytes(data)
    (folder / ANSWER).write_text(json.dumps({"checkpoint_hash": checkpoint_hash,
                                             "sha256": hashlib.sha256(data).hexdigest()}))
    return 0


# -- the evaluate process: a child for the export, then the artefact as a policy_fn ----------------------

def export_in_child(folder: Path, exp, *, workspace: str | None, checkpoint: str, label: str,
                    timeout_s: float = 900.0) -> Path:
    """Run the export child on `exp`'s policy; the artefact's path, or PolicyExportError saying why not."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in (ARTEFACT, ANSWER):
        (folder / name).unlink(missing_ok=True)
    (folder / REQUEST).write_text(json.dumps({"config": exp.model_dump(mode="json"), "workspace": workspace,
                                              "checkpoint": checkpoint, "label": label}))
    from navlab.lab import launcher
    from navlab.lab.processes import child_env

    # Its own session, killed as a group afterwards: nothing the plugins start outlives the export.
    child = launcher.popen([sys.executable, "-m", "navlab.lab.policy_export", str(folder)], cwd=folder,
                           env=child_env(), start_new_session=True, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        log, _ = child.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        log = f"(killed after {timeout_s:g} s)"
    finally:
        try:
            os.killpg(child.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        child.wait()
    sys.stderr.write(log or "")  # the child's output belongs in the job's log
    answer = json.loads((folder / ANSWER).read_text()) if (folder / ANSWER).is_file() else {}
    if child.returncode != 0 or "error" in answer or not (folder / ARTEFACT).is_file():
        why = answer.get("error") or (log or "").strip().splitlines()[-1:] or [f"exit {child.returncode}"]
        raise PolicyExportError(f"the plugin policy was not exported for evaluation: "
                                f"{why if isinstance(why, str) else why[0]}; no result was written")
    return folder / ARTEFACT


def load_exported(path: Path):
    """(policy_fn(params, obs [75]) -> [3], params, sha256) of an exported policy; params are baked in.

    The rule of ``custom_vmap`` flattens any number of vmapped axes into the exported batch axis, so
    the sweep's vmap (and a vmap of that) calls the exported function once on the whole batch.
    """
    import jax
    import jax.numpy as jnp
    from jax import export

    data = Path(path).read_bytes()
    exported = export.deserialize(bytearray(data))

    @jax.custom_batching.custom_vmap
    def batched(obs):  # obs [k, 75] -> [k, 3]
        return exported.call(obs)

    @batched.def_vmap
    def _rule(axis_size, in_batched, obs):
        if not in_batched[0]:
            return batched(obs), False
        n, k = obs.shape[0], obs.shape[1]
        return batched(obs.reshape(n * k, OBS_DIM)).reshape(n, k, COMMAND_DIM), True

    def policy_fn(params: Any, obs):
        return batched(jnp.asarray(obs, jnp.float32)[None])[0]

    return policy_fn, {}, hashlib.sha256(data).hexdigest()


def drop_run_dir_from_path(run_dir: Path) -> None:
    """The job runs in its run directory, which the export child may write: Python must never import a
    module from there (``python -m`` puts the working directory first on ``sys.path``)."""
    here = {str(Path(run_dir).resolve()), ""}
    sys.path[:] = [p for p in sys.path if p not in here and str(Path(p or ".").resolve()) not in here]


if __name__ == "__main__":
    sys.exit(_child_main(Path(sys.argv[1])))

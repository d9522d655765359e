"""Checkpoints: a parameter / optimiser-state pytree + config + metrics in one file with a sha256.

A checkpoint is a single ``.npz`` file: one array per pytree leaf (``leaf_00000`` …, in the
flattening order of the pytree), ``__meta__`` (UTF-8 JSON: kind, network spec, config, metrics,
leaf paths, dtypes, shapes) and ``__hash__`` (sha256 over the metadata and every leaf's path,
dtype, shape and bytes). Writing is atomic (temporary file + rename).

Loading needs a *template* pytree (what the trainer's ``init`` returns): the stored leaves are put
back into the template's structure, so the round trip is exact, and a checkpoint whose network
spec, leaf paths or shapes differ from the template's is refused with
:class:`~navlab.sim.errors.CheckpointMismatchError` naming the first differences.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.errors import CheckpointError, CheckpointMismatchError

FORMAT_VERSION = 1


def to_jsonable(obj: Any) -> Any:
    """Dataclasses, tuples, numpy / jax scalars -> plain JSON values (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (np.generic, jax.Array, np.ndarray)):
        arr = np.asarray(obj)
        return arr.item() if arr.ndim == 0 else arr.tolist()
    return obj


def _canonical(obj: Any) -> str:
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)


def _leaves(tree: Any) -> tuple[list[str], list[np.ndarray]]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    paths = [jax.tree_util.keystr(p) for p, _ in flat]
    arrays = [np.asarray(jax.device_get(x)) for _, x in flat]
    return paths, arrays


def _digest(meta_json: str, paths: list[str], arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256(meta_json.encode())
    for p, a in zip(paths, arrays):
        h.update(f"{p}|{a.dtype.str}|{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


class Checkpoint(NamedTuple):
    """A loaded checkpoint: the restored pytree and what was stored beside it."""

    state: Any
    kind: str
    network: Any
    config: Any
    metrics: dict
    sha256: str


def save_checkpoint(path: str | os.PathLike, state: Any, *, kind: str, network: Any, config: Any,
                    metrics: dict | None = None) -> str:
    """Write ``state`` (any pytree of arrays) with its network spec, config and metrics.

    ``kind`` names the trainer ("bc", "trajectory", "iql", …). Returns the sha256 content hash.
    """
    paths, arrays = _leaves(state)
    meta = {
        "format": FORMAT_VERSION,
        "kind": kind,
        "network": to_jsonable(network),
        "config": to_jsonable(config),
        "metrics": to_jsonable(metrics or {}),
        "paths": paths,
        "dtypes": [a.dtype.str for a in arrays],
        "shapes": [list(a.shape) for a in arrays],
    }
    meta_json = _canonical(meta)
    digest = _digest(meta_json, paths, arrays)
    payload = {f"leaf_{i:05d}": a for i, a in enumerate(arrays)}
    payload["__meta__"] = np.frombuffer(meta_json.encode(), dtype=np.uint8)
    payload["__hash__"] = np.frombuffer(digest.encode(), dtype=np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **payload)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return digest


def read_checkpoint_meta(path: str | os.PathLike) -> dict:
    """The metadata of a checkpoint (kind, network, config, metrics, paths, sha256) without its arrays."""
    with _open(path) as z:
        meta = json.loads(bytes(z["__meta__"]).decode())
        meta["sha256"] = bytes(z["__hash__"]).decode()
    return meta


def _open(path: str | os.PathLike):
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist; pass the path of a file "
                              f"written by save_checkpoint")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one kind of error here
        raise CheckpointError(f"checkpoint {str(path)!r} is not a readable .npz file ({exc}); "
                              f"it may be truncated — use an earlier checkpoint") from exc


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            # a field added to a spec after the checkpoint was written reads as its None default (e.g.
            # NetworkSpec.tracker_head): older checkpoints of the same network keep loading
            out += _diff(a.get(k, None if b.get(k, 0) is None else "<missing>"), b.get(k, "<missing>"),
                         f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')}: checkpoint has {a!r}, expected {b!r}"]


def _read_verified(path: str | os.PathLike) -> tuple[dict, list[np.ndarray], str]:
    """(metadata, leaves, sha256) of a checkpoint whose content matches its stored hash."""
    with _open(path) as z:
        try:
            meta_json = bytes(z["__meta__"]).decode()
            stored_hash = bytes(z["__hash__"]).decode()
            meta = json.loads(meta_json)
            arrays = [z[f"leaf_{i:05d}"] for i in range(len(meta["paths"]))]
        except KeyError as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} lacks entry {exc}; it was not written by "
                                  f"save_checkpoint or is damaged") from exc
    if _digest(meta_json, meta["paths"], arrays) != stored_hash:
        raise CheckpointError(f"checkpoint {str(path)!r} fails its sha256 check (stored {stored_hash[:12]}…); "
                              f"the file is corrupted — use an earlier checkpoint")
    return meta, arrays, stored_hash


def verified_hash(path: str | os.PathLike) -> str:
    """The sha256 of a checkpoint after checking its content against it (no network needed)."""
    return _read_verified(path)[2]


def load_checkpoint(path: str | os.PathLike, template: Any, *, kind: str | None = None,
                    network: Any = None, config: Any = None) -> Checkpoint:
    """Read a checkpoint into the structure of ``template``, verifying hash, kind, network and config.

    ``network`` / ``config`` (dataclasses or dicts), when given, must equal what was stored;
    the stored leaves must have the template's paths, shapes and dtypes. Any difference raises
    :class:`CheckpointMismatchError` listing it; a failed hash raises :class:`CheckpointError`.
    """
    meta, arrays, stored_hash = _read_verified(path)
    problems: list[str] = []
    if kind is not None and meta["kind"] != kind:
        problems.append(f"kind: checkpoint is from trainer {meta['kind']!r}, expected {kind!r}")
    if network is not None:
        problems += [f"network.{d}" for d in _diff(meta["network"], to_jsonable(network))]
    if config is not None:
        problems += [f"config.{d}" for d in _diff(meta["config"], to_jsonable(config))]
    t_paths, t_arrays = _leaves(template)
    if t_paths != meta["paths"]:
        missing = sorted(set(t_paths) - set(meta["paths"]))[:3]
        extra = sorted(set(meta["paths"]) - set(t_paths))[:3]
        problems.append(f"parameters: structure differs (missing {missing}, unexpected {extra})")
    else:
        for p, a, t in zip(t_paths, arrays, t_arrays):
            if a.shape != t.shape or a.dtype != t.dtype:
                problems.append(f"parameter {p}: checkpoint has {a.dtype}{list(a.shape)}, "
                                f"network expects {t.dtype}{list(t.shape)}")
    if problems:
        shown = "; ".join(problems[:6]) + (f"; … {len(problems) - 6} more" if len(problems) > 6 else "")
        raise CheckpointMismatchError(
            f"checkpoint {str(path)!r} does not match the network it is loaded into: {shown}. "
            f"Load it with the config it was trained with (read_checkpoint_meta shows it), or train anew.")
    treedef = jax.tree_util.tree_structure(template)
    state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in arrays])
    return Checkpoint(state=state, kind=meta["kind"], network=meta["network"], config=meta["config"],
                      metrics=meta["metrics"], sha256=stored_hash)

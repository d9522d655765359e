"""The locomotion policy file: a small ``.npz`` with the actor, its observation normaliser and the
training record.

Arrays: ``w0, b0, w1, b1, ...`` (actor MLP layers, swish between, tanh on the output [12]),
``obs_mean`` [48], ``obs_std`` [48]; ``record`` = UTF-8 JSON bytes (steps, wall_clock_s, device,
jax_version, seed, config, final_tracking {err_vx, err_vy, err_vyaw, fall_rate}, ``trained``:
False for a fresh, untrained file); ``sha256`` = hex digest over the record JSON and every array's
name, dtype, shape and bytes. Writing is atomic (temporary file + rename).

:func:`load_policy` refuses a missing, truncated or corrupt file, wrong shapes, non-finite weights
and a hash mismatch with :class:`Go1PolicyError`, saying what to do.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from navlab.sim.errors import Go1PolicyError

POLICY_FILE = "go1_policy.npz"
OBS_DIM, ACTION_DIM = 48, 12
SHIPPED_DIR = Path(__file__).resolve().parent / "go1_policy"
SHIPPED_PATH = SHIPPED_DIR / POLICY_FILE
HOW_TO_TRAIN = ("train one with `nodrift navlab train-locomotion --out DIR` (or `python3 -m "
                "navlab.sim.locomotion.train --out DIR` on a GPU) and pass its path as Go1Config(policy_path=...), "
                f"or ship it at {SHIPPED_PATH}")


@dataclasses.dataclass(frozen=True)
class Go1Policy:
    """layers: [{"w" [n_in, n_out], "b" [n_out]}, ...] (48 -> ... -> 12); obs_mean / obs_std [48]."""

    layers: list
    obs_mean: np.ndarray
    obs_std: np.ndarray
    record: dict

    def replace(self, **kw: Any) -> "Go1Policy":
        return dataclasses.replace(self, **kw)

    def as_jax(self) -> dict:
        """{"mlp": [{"w", "b"}...], "norm": {"mean", "std"}} as jax arrays (a pytree for jit)."""
        import jax.numpy as jnp

        return {"mlp": [{"w": jnp.asarray(l["w"]), "b": jnp.asarray(l["b"])} for l in self.layers],
                "norm": {"mean": jnp.asarray(self.obs_mean), "std": jnp.asarray(self.obs_std)}}


def _arrays(policy: Go1Policy) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for i, l in enumerate(policy.layers):
        out[f"w{i}"] = np.asarray(l["w"], np.float32)
        out[f"b{i}"] = np.asarray(l["b"], np.float32)
    out["obs_mean"] = np.asarray(policy.obs_mean, np.float32)
    out["obs_std"] = np.asarray(policy.obs_std, np.float32)
    return out


def _digest(record_json: str, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256(record_json.encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _check_shapes(arrays: dict[str, np.ndarray], where: str) -> int:
    n_layers = sum(1 for k in arrays if k.startswith("w"))
    if n_layers < 1:
        raise Go1PolicyError(f"{where}: no actor layers (w0, b0, ...) in the policy file; {HOW_TO_TRAIN}")
    prev = OBS_DIM
    for i in range(n_layers):
        w, b = arrays.get(f"w{i}"), arrays.get(f"b{i}")
        if w is None or b is None or w.ndim != 2 or w.shape[0] != prev or b.shape != (w.shape[1],):
            got = None if w is None else tuple(w.shape)
            raise Go1PolicyError(
                f"{where}: actor layer {i} has weight shape {got} and bias shape "
                f"{None if b is None else tuple(b.shape)}, expected ({prev}, n) and (n,): the file is not a "
                f"48 -> ... -> 12 Go1 locomotion policy; {HOW_TO_TRAIN}")
        prev = w.shape[1]
    if prev != ACTION_DIM:
        raise Go1PolicyError(f"{where}: the actor outputs {prev} values, expected {ACTION_DIM} joint "
                             f"targets; {HOW_TO_TRAIN}")
    for k in ("obs_mean", "obs_std"):
        if arrays.get(k) is None or arrays[k].shape != (OBS_DIM,):
            raise Go1PolicyError(f"{where}: {k} has shape {None if arrays.get(k) is None else arrays[k].shape}, "
                                 f"expected ({OBS_DIM},); {HOW_TO_TRAIN}")
    if not all(np.all(np.isfinite(a)) for a in arrays.values()):
        raise Go1PolicyError(f"{where}: the policy file holds non-finite weights; {HOW_TO_TRAIN}")
    if np.any(arrays["obs_std"] <= 0):
        raise Go1PolicyError(f"{where}: obs_std has non-positive entries; {HOW_TO_TRAIN}")
    return n_layers


def save_policy(path: str | os.PathLike, policy: Go1Policy) -> Path:
    """Write ``policy`` to ``path`` atomically; returns the path."""
    path = Path(path)
    arrays = _arrays(policy)
    _check_shapes(arrays, str(path))
    record_json = json.dumps(policy.record, sort_keys=True, default=str)
    digest = _digest(record_json, arrays)
    buf = io.BytesIO()
    np.savez(buf, record=np.frombuffer(record_json.encode(), np.uint8),
             sha256=np.frombuffer(digest.encode(), np.uint8), **arrays)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path


def load_policy(path: str | os.PathLike | None = None) -> Go1Policy:
    """Read and verify a policy file (default: the shipped one). Raises :class:`Go1PolicyError`."""
    path = Path(path) if path is not None else SHIPPED_PATH
    if not path.is_file():
        raise Go1PolicyError(f"no Go1 locomotion policy file at {path}; {HOW_TO_TRAIN}")
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as e:
        raise Go1PolicyError(f"{path}: the Go1 policy file is truncated or corrupt ({type(e).__name__}: {e}); "
                             f"{HOW_TO_TRAIN}") from None
    if "record" not in raw or "sha256" not in raw:
        raise Go1PolicyError(f"{path}: not a Go1 policy file (no record / sha256 entry); {HOW_TO_TRAIN}")
    try:
        record_json = raw.pop("record").tobytes().decode()
        stored = raw.pop("sha256").tobytes().decode()
        record = json.loads(record_json)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise Go1PolicyError(f"{path}: the policy record is unreadable ({e}); {HOW_TO_TRAIN}") from None
    n_layers = _check_shapes(raw, str(path))
    if _digest(record_json, raw) != stored:
        raise Go1PolicyError(f"{path}: sha256 mismatch — the weights or record were changed after writing; "
                             f"{HOW_TO_TRAIN}")
    layers = [{"w": raw[f"w{i}"], "b": raw[f"b{i}"]} for i in range(n_layers)]
    return Go1Policy(layers=layers, obs_mean=raw["obs_mean"], obs_std=raw["obs_std"], record=record)


def untrained_policy(seed: int = 0, hidden: tuple[int, ...] = (512, 256, 128)) -> Go1Policy:
    """A freshly initialised actor (final layer × 0.01, so it outputs ≈ 0 = stand) whose record
    says ``trained: False``: for tests and benchmarks of the body's cost, never for results."""
    rng = np.random.default_rng(seed)
    sizes = (OBS_DIM, *hidden, ACTION_DIM)
    layers = []
    for i in range(len(sizes) - 1):
        scale = 0.01 if i == len(sizes) - 2 else 1.0
        layers.append({"w": (rng.standard_normal((sizes[i], sizes[i + 1])) * scale / np.sqrt(sizes[i])
                             ).astype(np.float32), "b": np.zeros(sizes[i + 1], np.float32)})
    return Go1Policy(layers=layers, obs_mean=np.zeros(OBS_DIM, np.float32), obs_std=np.ones(OBS_DIM, np.float32),
                     record={"trained": False, "note": "freshly initialised, untrained: not a locomotion policy",
                             "seed": seed, "steps": 0})


def policy_action(params: dict, obs):
    """Deterministic action [..., 12] in [-1, 1] of ``Go1Policy.as_jax()`` params on obs [..., 48]."""
    import jax

    from navlab.sim.nets import mlp_apply, normalize

    return jax.numpy.tanh(mlp_apply(params["mlp"], normalize(params["norm"], obs), jax.nn.swish))

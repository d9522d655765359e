"""Expert datasets: batched expert rollouts written as chunked .npz files plus a manifest.

Layout of ``out_dir``: ``chunk_00000.npz`` ... and ``manifest.json`` with, per chunk, its file
name, transition count, byte size and sha256; ``load_dataset`` verifies every hash and size.

Per transition (N = transitions in a chunk):
  obs [N, 75], action [N, 3] (expert command), next_obs [N, 75], done [N] bool,
  reward [N] (scaled sum), reward_terms [N, 5] (unscaled, order ``REWARD_TERMS``),
  waypoints [N, 10, 2]: the expert's own future positions at +0.5 s ... +5 s in the robot frame at
    this step (hindsight from the rollout; repeats the final position after the episode ends),
  pose [N, 3] (x, y, yaw world), goal [N, 2], episode [N] (global episode index), t [N] step index,
  privileged: trees [E, M, 2] and tree_mask [E, M] per episode of the chunk (``episode - episode0``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from navlab.config import EnvConfig, ExpertConfig, default_config, default_expert_config, validate_density
from navlab.env import REWARD_TERMS, make_env
from navlab.errors import DatasetError, EpisodesError
from navlab.expert import make_expert

FORMAT = "navlab-expert-v1"
WAYPOINTS, WAYPOINT_DT = 10, 0.5


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _make_rollout(env, act, segment: int):
    def seg(s):
        def body(s, _):
            a = jax.vmap(act)(s)
            n = jax.vmap(env.step_frozen)(s, a)
            rec = {"obs": s.obs, "action": a, "next_obs": n.obs, "done": n.done, "alive": ~s.done,
                   "reward": n.reward, "terms": jnp.stack([n.metrics[f"reward/{k}"] for k in REWARD_TERMS], -1),
                   "pose": jax.vmap(env.body.pose)(s.body), "t": s.t}
            return n, rec
        return jax.lax.scan(body, s, None, length=segment)
    return jax.jit(seg)


def _future_waypoints(pose: np.ndarray, alive: np.ndarray, steps_per_wp: int) -> np.ndarray:
    """pose [T, B, 3], alive [T, B] -> [T, B, 10, 2] future positions in the body frame."""
    T = pose.shape[0]
    last = np.maximum(alive.sum(0) - 1, 0)  # [B] last alive index
    idx = np.arange(T)[:, None, None] + steps_per_wp * np.arange(1, WAYPOINTS + 1)[None, None, :]
    idx = np.minimum(idx, last[None, :, None])  # [T, B, 10]
    b = np.arange(pose.shape[1])[None, :, None]
    fut = pose[idx, b, :2]  # [T, B, 10, 2]
    d = fut - pose[:, :, None, :2]
    c, s = np.cos(pose[:, :, None, 2]), np.sin(pose[:, :, None, 2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1).astype(np.float32)


def generate_expert_dataset(n_transitions: int, out_dir: str | Path, *, density: float = 0.04,
                            batch: int = 1024, chunk_size: int = 1_000_000, seed: int = 0,
                            env_config: EnvConfig | None = None,
                            expert_config: ExpertConfig | None = None, segment: int = 250) -> dict:
    """Roll out the expert in batches of ``batch`` whole episodes until ``n_transitions`` are
    collected; write chunks and ``manifest.json`` into ``out_dir``; return the manifest."""
    if isinstance(n_transitions, bool) or not isinstance(n_transitions, (int, np.integer)) or n_transitions <= 0:
        raise EpisodesError(f"n_transitions {n_transitions!r} must be a positive integer (paper: 8_650_000)")
    density = validate_density(density)
    cfg = (env_config or default_config()).replace(density=density)
    ecfg = expert_config or default_expert_config()
    env = make_env(cfg, privileged=True)
    act = make_expert(env, ecfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    reset = jax.jit(jax.vmap(env.reset))
    seg = _make_rollout(env, act, segment)
    t0 = time.time()
    key = jax.random.PRNGKey(seed)
    buf: dict[str, list] = {}
    n_buf, chunks, total, n_episodes, dropped = 0, [], 0, 0, 0
    outcomes = np.zeros(6, np.int64)

    def flush(final: bool):
        nonlocal buf, n_buf
        while n_buf >= chunk_size or (final and n_buf > 0):
            cat = {k: np.concatenate(v) for k, v in buf.items() if k not in ("trees", "tree_mask", "episode_ids")}
            take = min(chunk_size, n_buf)
            part = {k: v[:take] for k, v in cat.items()}
            rest = {k: v[take:] for k, v in cat.items()}
            trees = np.concatenate(buf["trees"]); mask = np.concatenate(buf["tree_mask"])
            ep0 = int(part["episode"][0]); ep1 = int(part["episode"][-1])
            e_ids = np.concatenate(buf["episode_ids"])
            sel = (e_ids >= ep0) & (e_ids <= ep1)
            name = f"chunk_{len(chunks):05d}.npz"
            np.savez(out / name, trees=trees[sel], tree_mask=mask[sel], episode0=np.int64(ep0),
                     **{k: v for k, v in part.items()})
            p = out / name
            chunks.append({"file": name, "n": int(take), "bytes": p.stat().st_size, "sha256": _sha256(p)})
            keep = e_ids >= (int(rest["episode"][0]) if take < n_buf else ep1 + 1)
            buf = {k: [v] for k, v in rest.items()}
            buf.update(trees=[trees[keep]], tree_mask=[mask[keep]], episode_ids=[e_ids[keep]])
            n_buf -= take

    while total < n_transitions:
        key, k_round = jax.random.split(key)
        s = reset(jax.random.split(k_round, batch))
        valid = np.asarray(s.episode.valid)
        recs = []
        for _ in range(0, cfg.episode_steps, segment):
            s, rec = seg(s)
            recs.append(jax.device_get(rec))
            if bool(jnp.all(s.done)):
                break
        r = {k: np.concatenate([x[k] for x in recs]) for k in recs[0]}  # [T, B, ...]
        alive = r["alive"] & valid[None, :]
        wps = _future_waypoints(r["pose"], r["alive"], int(round(WAYPOINT_DT / cfg.ctrl_dt)))
        ep_ids = n_episodes + np.cumsum(valid) - 1
        tb = np.nonzero(alive.T)  # (b, t) in episode-major order
        sel = (tb[1], tb[0])
        goal = np.asarray(s.episode.goal)
        rows = {"obs": r["obs"][sel], "action": r["action"][sel], "next_obs": r["next_obs"][sel],
                "done": r["done"][sel], "reward": r["reward"][sel], "reward_terms": r["terms"][sel],
                "waypoints": wps[sel], "pose": r["pose"][sel], "goal": goal[tb[0]],
                "episode": ep_ids[tb[0]].astype(np.int64), "t": r["t"][sel]}
        for k, v in rows.items():
            buf.setdefault(k, []).append(v)
        vb = np.flatnonzero(valid)
        buf.setdefault("trees", []).append(np.asarray(s.episode.forest.trees)[vb])
        buf.setdefault("tree_mask", []).append(np.asarray(s.episode.forest.mask)[vb])
        buf.setdefault("episode_ids", []).append(ep_ids[vb].astype(np.int64))
        outcomes += np.bincount(np.asarray(s.outcome)[vb], minlength=6)
        dropped += int(batch - valid.sum())
        n_episodes += int(valid.sum())
        n_new = int(alive.sum())
        total += n_new
        n_buf += n_new
        if total >= n_transitions:
            excess = total - n_transitions
            if excess:
                for k in rows:
                    buf[k][-1] = buf[k][-1][: len(buf[k][-1]) - excess]
                n_buf -= excess
                total = n_transitions
        flush(final=False)
    flush(final=True)
    manifest = {
        "format": FORMAT, "n_transitions": int(total), "chunks": chunks, "density": density, "seed": seed,
        "episodes": n_episodes, "dropped_invalid_episodes": dropped,
        "expert_outcomes": {k: int(v) for k, v in zip(["running", "success", "collision", "timeout", "fall", "invalid_action"], outcomes)},
        "reward_terms": list(REWARD_TERMS), "waypoints": {"n": WAYPOINTS, "dt_s": WAYPOINT_DT},
        "env_config": dataclasses.asdict(cfg), "expert_config": dataclasses.asdict(ecfg),
        "wall_s": time.time() - t0,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, default=str))
    return manifest


def load_manifest(path: str | Path) -> dict:
    p = Path(path) / "manifest.json"
    if not p.is_file():
        raise DatasetError(f"no manifest.json in {str(path)!r}; generate one with generate_expert_dataset(n, out_dir)")
    try:
        m = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{str(p)!r} is not valid JSON ({e}); regenerate the dataset") from e
    if m.get("format") != FORMAT:
        raise DatasetError(f"{str(p)!r} has format {m.get('format')!r}, expected {FORMAT!r}")
    return m


def load_dataset(path: str | Path, verify: bool = True) -> dict[str, np.ndarray]:
    """Load every chunk (hash- and size-checked) and concatenate the per-transition arrays.
    Per-episode privileged arrays come back as 'trees' [E, M, 2] and 'tree_mask' [E, M]."""
    m = load_manifest(path)
    parts: dict[str, list] = {}
    for c in m["chunks"]:
        f = Path(path) / c["file"]
        if not f.is_file():
            raise DatasetError(f"chunk {c['file']!r} listed in the manifest is missing from {str(path)!r}")
        size = f.stat().st_size
        if size != c["bytes"]:
            raise DatasetError(f"chunk {c['file']!r} has {size} bytes, the manifest says {c['bytes']} "
                               "(truncated or replaced); regenerate the dataset")
        if verify:
            got = _sha256(f)
            if got != c["sha256"]:
                raise DatasetError(f"chunk {c['file']!r} has sha256 {got[:16]}..., the manifest says "
                                   f"{c['sha256'][:16]}...; the file was modified - regenerate it")
        try:
            with np.load(f) as z:
                for k in z.files:
                    if k != "episode0":
                        parts.setdefault(k, []).append(z[k])
        except Exception as e:
            raise DatasetError(f"chunk {c['file']!r} cannot be read ({type(e).__name__}: {e})") from e
    return {k: np.concatenate(v) for k, v in parts.items()}

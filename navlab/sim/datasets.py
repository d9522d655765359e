"""Expert datasets: batched expert rollouts written as chunked .npz files plus a manifest.

Layout of ``out_dir``: ``chunk_00000.npz`` ... and ``manifest.json`` with, per chunk, its file
name, transition count, byte size and sha256; ``load_dataset`` verifies every hash and size.

Per transition (N = transitions in a chunk):
  obs [N, 75], action [N, 3] (expert command, the label), executed [N, 3] (the command the env ran:
  the expert's unless ``action_noise`` perturbs it), next_obs [N, 75], done [N] bool,
  reward [N] (scaled sum), reward_terms [N, 5] (unscaled, order ``REWARD_TERMS``),
  waypoints [N, 10, 2]: the expert's own future positions at +0.5 s ... +5 s in the robot frame at
    this step (hindsight from the rollout; repeats the final position after the episode ends),
  pose [N, 3] (x, y, yaw world), goal [N, 2], episode [N] (global episode index), t [N] step index,
  privileged: trees [E, M, 2] and tree_mask [E, M] per episode of the chunk (``episode - episode0``).
Rows are whole episodes, contiguous and in episode order (t = 0, 1, ...); an episode may continue in
the next chunk (both chunks then carry its trees); only the last episode may be cut, at exactly
``n_transitions`` rows. Generation: ``batch`` auto-resetting envs in fixed-shape ``segment``-step
scans (see ``_Rollout``); episodes are numbered in the order they start.

Demonstration changes (a card's ``dataset``): expert layers change the expert's command before it
is executed and labelled (navlab.sim.expert); data transforms (plugins, ``PLUGIN_DATA_TRANSFORMS``)
rewrite the generated rows before they are written (``apply_transforms``). A transformed dataset
keeps every key, dtype and per-row shape; its rows stay grouped in chunks whose ``episode0`` is the
smallest episode they hold, but need no longer be whole episodes in order.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from navlab.sim.config import EnvConfig, ExpertConfig, default_config, default_expert_config, validate_density
from navlab.sim.env import REWARD_TERMS, make_env
from navlab.sim.files import sha256_file
from navlab.sim.errors import DatasetError, EpisodesError
from navlab.sim.expert import make_expert, resolve_layers
from navlab.sim.plugin_tables import instantiate

FORMAT = "navlab-expert-v1"
WAYPOINTS, WAYPOINT_DT = 10, 0.5
#: Data-transform factories registered by plugins, by name: ``factory(**params) -> transform(arrays, rng)
#: -> arrays``. Filled in the job process by navlab.lab.trainers.install_plugins.
PLUGIN_DATA_TRANSFORMS: dict[str, Callable] = {}
#: The per-transition arrays (what a data transform gets and returns): dtype and per-row shape.
ROWS = {"obs": ("float32", (75,)), "action": ("float32", (3,)), "executed": ("float32", (3,)),
        "next_obs": ("float32", (75,)), "done": ("bool", ()), "reward": ("float32", ()),
        "reward_terms": ("float32", (len(REWARD_TERMS),)), "waypoints": ("float32", (WAYPOINTS, 2)),
        "pose": ("float32", (3,)), "goal": ("float32", (2,)), "episode": ("int64", ()), "t": ("int32", ())}
#: A transform may change the row count within the envelope's order of magnitude (a factor 10 ** 0.5).
ROW_FACTOR = 10 ** 0.5


class _Rollout:
    """Fixed-shape batched expert rollout with per-environment auto-reset from a pool.

    ``batch`` envs step together. A pool of ``2 * refill`` fresh episodes (forest, start, goal,
    planner field and the reset State, valid entries first) lives on the device; when an env's
    episode ends it takes the next pool entry in place (at most ``per_step`` envs per step, the
    others wait one step) and the episode gets the next uid. Fresh planner fields are computed only
    for pool refills (``refill`` episodes at a time, when fewer than ``refill`` are left), never for
    running envs. Episodes with uid >= ``stop_uid`` are not started (the host lowers it once the
    episodes before it already hold enough transitions).
    """

    def __init__(self, env, act, batch: int, segment: int, refill: int, per_step: int,
                 action_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.env, self.batch, self.segment, self.refill = env, batch, segment, refill
        self.per_step = per_step
        self.noise = tuple(float(x) for x in action_noise)
        self._fresh = jax.jit(self._fresh_impl)
        self._merge = jax.jit(self._merge_impl)
        self._segment = jax.jit(lambda c, pool, stop, nk: self._segment_impl(act, c, pool, stop, nk))

    def _fresh_impl(self, key):
        """key -> (State [R] with valid entries first, n_valid [], valid [R])."""
        s = jax.vmap(self.env.reset)(jax.random.split(key, self.refill))
        valid = s.episode.valid
        order = jnp.argsort(~valid, stable=True)
        return jax.tree_util.tree_map(lambda x: x[order], s), jnp.sum(valid).astype(jnp.int32), valid

    def _merge_impl(self, pool, ptr, n_avail, fresh, n_fresh):
        """Keep pool[ptr:n_avail] then fresh[:n_fresh] (capacity 2R; the caller refills only when
        fewer than R are left, so nothing is cut)."""
        cap = 2 * self.refill
        left = n_avail - ptr
        i = jnp.arange(cap)
        idx = jnp.where(i < left, ptr + i, cap + i - left)
        both = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b])[jnp.clip(idx, 0, cap + self.refill - 1)],
                                      pool, fresh)
        return both, jnp.minimum(left + n_fresh, cap).astype(jnp.int32)

    def _segment_impl(self, act, carry, pool, stop_uid, noise_key):
        env, k = self.env, self.per_step
        s, uid, ptr, n_avail, next_uid = carry
        s = s.replace(done=s.done | (uid >= stop_uid))  # episodes no longer needed stop here

        def body(c, _):
            s, uid, ptr, next_uid = c
            a = jax.vmap(act)(s)
            x = self._perturb(a, noise_key, uid, s.t)
            n = jax.vmap(env.step_frozen)(s, x)
            rec = {"obs": s.obs, "action": a, "executed": x, "next_obs": n.obs, "done": n.done, "alive": ~s.done,
                   "reward": n.reward, "terms": jnp.stack([n.metrics[f"reward/{k}"] for k in REWARD_TERMS], -1),
                   "pose": jax.vmap(env.body.pose)(s.body), "t": s.t, "uid": uid, "outcome": n.outcome}
            # auto-reset: finished envs take the next pool entries, in env order, at most k per step
            rank = jnp.cumsum(n.done.astype(jnp.int32)) - 1
            ok = n.done & (rank < k) & (ptr + rank < n_avail) & (next_uid + rank < stop_uid)
            cnt = jnp.sum(ok).astype(jnp.int32)
            env_idx = jnp.nonzero(ok, size=k, fill_value=self.batch)[0]
            pool_idx = jnp.clip(ptr + jnp.arange(k), 0, 2 * self.refill - 1)
            n = jax.tree_util.tree_map(lambda x, p: x.at[env_idx].set(p[pool_idx], mode="drop"), n, pool)
            uid = uid.at[env_idx].set(next_uid + jnp.arange(k, dtype=jnp.int32), mode="drop")
            return (n, uid, ptr + cnt, next_uid + cnt), rec

        (s, uid, ptr, next_uid), rec = jax.lax.scan(body, (s, uid, ptr, next_uid), None, length=self.segment)
        return (s, uid, ptr, n_avail, next_uid), rec

    def _perturb(self, a: jax.Array, key: jax.Array, uid: jax.Array, t: jax.Array) -> jax.Array:
        """The command the env executes: the expert's, plus Gaussian noise of std ``action_noise``
        (per component, keyed by episode and step so a dataset is reproducible), clipped to the
        command box. Labels stay the expert's clean command: the student sees states off the
        expert's path and the expert's correction there (DART, Laskey et al. 2017)."""
        if not any(self.noise):
            return a
        keys = jax.vmap(lambda u, k: jax.random.fold_in(jax.random.fold_in(key, u), k))(uid, t)
        eps = jax.vmap(lambda k: jax.random.normal(k, (3,)))(keys)
        return jnp.clip(a + eps * jnp.asarray(self.noise, jnp.float32), self.env.cmd_low, self.env.cmd_high)


@functools.lru_cache(maxsize=4)
def _rollout_for(cfg: EnvConfig, ecfg: ExpertConfig, batch: int, segment: int, refill: int,
                 action_noise: tuple[float, float, float], layers: tuple = ()) -> _Rollout:
    """One compiled rollout per configuration (a second dataset in the process skips compilation)."""
    env = make_env(cfg, privileged=True)
    return _Rollout(env, make_expert(env, ecfg, layers), batch, segment, refill, per_step=max(4, batch // 64),
                    action_noise=action_noise)


def check_transformed(before: Mapping[str, np.ndarray], after, name: str, *, rows: bool = True) -> None:
    """Refuse a transform's output unless it has the same keys, dtypes and per-row shapes, one row count
    for every key and (``rows``) that count within ``ROW_FACTOR`` of the input's."""
    where = f"data transform {name!r}"
    if not isinstance(after, Mapping):
        raise DatasetError(f"{where} returned {type(after).__name__}; it must return the dict of arrays it was given, "
                           "transformed (same keys)")
    if set(after) != set(before):
        raise DatasetError(f"{where} returned keys {sorted(after)}; expected the same keys as its input, "
                           f"{sorted(before)} (missing {sorted(set(before) - set(after))}, extra "
                           f"{sorted(set(after) - set(before))})")
    counts = set()
    for k, v in before.items():
        got = after[k]
        if not isinstance(got, np.ndarray) or got.dtype != v.dtype or got.shape[1:] != v.shape[1:]:
            shape = getattr(got, "shape", None)
            raise DatasetError(f"{where} returned {k!r} as {type(got).__name__} {getattr(got, 'dtype', '')} "
                               f"{shape}; expected a numpy array of dtype {v.dtype} and rows of shape "
                               f"{v.shape[1:]} (any row count)")
        counts.add(got.shape[0])
        if got.dtype.kind == "f" and np.all(np.isfinite(v)) and not np.all(np.isfinite(got)):
            raise DatasetError(f"{where} returned NaN/inf in {k!r}, whose input was finite; return finite values")
    if len(counts) != 1:
        raise DatasetError(f"{where} returned arrays of different row counts {sorted(counts)}; every key must keep "
                           "one row per transition")
    n, n0 = counts.pop(), len(before["t"])
    if rows and not (n0 / ROW_FACTOR <= n <= n0 * ROW_FACTOR and n > 0):
        raise DatasetError(f"{where} turned {n0} rows into {n}; keep the row count within a factor "
                           f"{ROW_FACTOR:.2f} of its input (the envelope's order of magnitude)")


def apply_transforms(arrays: dict[str, np.ndarray], refs: Sequence[tuple[str, Mapping[str, float]]],
                     seed: int) -> dict[str, np.ndarray]:
    """Run the data transforms ``[(name, params), ...]`` in order, each checked (``check_transformed``);
    transform i gets ``np.random.default_rng([seed, i])`` so a dataset is reproducible."""
    for i, (name, params) in enumerate(refs):
        transform = instantiate(PLUGIN_DATA_TRANSFORMS, "data_transform", name, params,
                                "transform(arrays, rng) -> arrays", DatasetError)
        out = transform({k: v.copy() for k, v in arrays.items()}, np.random.default_rng([seed, i]))
        check_transformed(arrays, out, name)
        arrays = dict(out)
    return arrays


def _waypoints(pose: np.ndarray, steps_per_wp: int) -> np.ndarray:
    """pose [T, 3] of ONE episode -> [T, 10, 2]: positions at +steps_per_wp * (1..10) steps in the
    robot frame at each step, repeating the episode's final position after it ends."""
    T = pose.shape[0]
    idx = np.minimum(np.arange(T)[:, None] + steps_per_wp * np.arange(1, WAYPOINTS + 1)[None, :], T - 1)
    d = pose[idx, :2] - pose[:, None, :2]
    c, s = np.cos(pose[:, None, 2]), np.sin(pose[:, None, 2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1).astype(np.float32)


class _ChunkWriter:
    """Episode blocks in, ``chunk_size``-row .npz chunks out (an episode may span two chunks; each
    chunk carries the privileged trees of every episode it holds rows of)."""

    def __init__(self, out: Path, chunk_size: int):
        self.out, self.chunk_size = out, chunk_size
        self.blocks: list[dict] = []
        self.n_buf = 0
        self.chunks: list[dict] = []

    def add(self, rows: dict, trees: np.ndarray, mask: np.ndarray) -> None:
        self.blocks.append({"rows": rows, "trees": trees, "mask": mask})
        self.n_buf += len(rows["t"])
        while self.n_buf >= self.chunk_size:
            self._write(self.chunk_size)

    def close(self) -> None:
        if self.n_buf:
            self._write(self.n_buf)

    def _write(self, take: int) -> None:
        parts, trees, masks, got = [], [], [], 0
        while got < take:
            blk = self.blocks[0]
            n = len(blk["rows"]["t"])
            use = min(n, take - got)
            parts.append({k: v[:use] for k, v in blk["rows"].items()})
            trees.append(blk["trees"]); masks.append(blk["mask"])
            if use == n:
                self.blocks.pop(0)
            else:
                blk["rows"] = {k: v[use:] for k, v in blk["rows"].items()}
            got += use
        part = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        self.chunks.append(_save_chunk(self.out, len(self.chunks), part, np.stack(trees), np.stack(masks)))
        self.n_buf -= take


def _save_chunk(out: Path, index: int, part: dict, trees: np.ndarray, masks: np.ndarray) -> dict:
    name = f"chunk_{index:05d}.npz"
    p = out / name
    np.savez(p, trees=trees, tree_mask=masks, episode0=np.int64(part["episode"].min()), **part)
    return {"file": name, "n": int(len(part["t"])), "bytes": p.stat().st_size, "sha256": sha256_file(p)}


class _Collector:
    """Episode blocks kept in memory until the data transforms have run, then written in chunks; each
    chunk carries the trees of episodes episode0..max of its rows."""

    def __init__(self, out: Path, chunk_size: int, transforms, seed: int):
        self.out, self.chunk_size, self.transforms, self.seed = out, chunk_size, transforms, seed
        self.rows: list[dict] = []
        self.trees: list[np.ndarray] = []
        self.masks: list[np.ndarray] = []
        self.chunks: list[dict] = []
        self.rows_generated = 0

    def add(self, rows: dict, trees: np.ndarray, mask: np.ndarray) -> None:
        self.rows.append(rows)
        self.trees.append(trees); self.masks.append(mask)  # episodes arrive in order: index = episode

    def close(self) -> None:
        arrays = {k: np.concatenate([r[k] for r in self.rows]) for k in self.rows[0]}
        self.rows_generated = len(arrays["t"])
        arrays = apply_transforms(arrays, self.transforms, self.seed)
        ep = arrays["episode"]
        if ep.size and (ep.min() < 0 or ep.max() >= len(self.trees)):
            raise DatasetError(f"the data transforms returned episode ids {int(ep.min())}..{int(ep.max())}; they must "
                               f"stay ids of generated episodes, 0..{len(self.trees) - 1} (keep the rows' 'episode')")
        trees, masks = np.stack(self.trees), np.stack(self.masks)
        for i, a in enumerate(range(0, len(ep), self.chunk_size)):
            part = {k: v[a:a + self.chunk_size] for k, v in arrays.items()}
            e0, e1 = int(part["episode"].min()), int(part["episode"].max())
            self.chunks.append(_save_chunk(self.out, i, part, trees[e0:e1 + 1], masks[e0:e1 + 1]))


def generate_expert_dataset(n_transitions: int, out_dir: str | Path, *, density: float = 0.04,
                            batch: int = 256, chunk_size: int = 1_000_000, seed: int = 0,
                            env_config: EnvConfig | None = None,
                            expert_config: ExpertConfig | None = None, segment: int = 100,
                            refill: int | None = None,
                            action_noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
                            expert_layers: Sequence[tuple[str, Mapping[str, float]]] = (),
                            transforms: Sequence[tuple[str, Mapping[str, float]]] = ()) -> dict:
    """Roll out the expert in ``batch`` auto-resetting envs until ``n_transitions`` are collected;
    write chunks and ``manifest.json`` into ``out_dir``; return the manifest.

    Episodes are numbered in the order they start (pool order: the JAX sampler's valid episodes,
    invalid ones dropped and counted) and written whole, in that order, truncated at exactly
    ``n_transitions`` rows: the dataset is the first episodes of one i.i.d. stream, with no bias
    towards short episodes. Device work is ``segment``-step scans of fixed shape [batch];
    ``refill`` (default max(batch // 4, 16)) fresh planner fields are computed at a time.
    ``action_noise`` (std of vx, vy, vyaw; default none) perturbs the executed command while the
    label ``action`` stays the expert's (see ``_Rollout._perturb``); rows then hold ``executed``.
    ``expert_layers`` [(name, params), ...] (plugins, navlab.sim.expert.PLUGIN_EXPERT_LAYERS) change the
    expert's command, executed and labelled; ``transforms`` [(name, params), ...]
    (``PLUGIN_DATA_TRANSFORMS``) rewrite the rows before they are written (in memory: the dataset must
    fit in RAM); the manifest records both."""
    noise = tuple(float(x) for x in action_noise)
    if len(noise) != 3 or not all(np.isfinite(x) and x >= 0 for x in noise):
        raise DatasetError(f"action_noise {action_noise!r} must be three finite stds >= 0 (vx, vy, vyaw), e.g. (0.2, 0.0, 0.3)")
    if isinstance(n_transitions, bool) or not isinstance(n_transitions, (int, np.integer)) or n_transitions <= 0:
        raise EpisodesError(f"n_transitions {n_transitions!r} must be a positive integer (paper: 8_650_000)")
    density = validate_density(density)
    cfg = (env_config or default_config()).replace(density=density)
    ecfg = expert_config or default_expert_config()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    refill = int(refill or max(batch // 4, 16))
    layer_refs = [(str(n), {k: float(v) for k, v in dict(p).items()}) for n, p in expert_layers]
    transform_refs = [(str(n), {k: float(v) for k, v in dict(p).items()}) for n, p in transforms]
    ro = _rollout_for(cfg, ecfg, int(batch), int(segment), refill, noise, resolve_layers(layer_refs))
    noise_key = jax.random.fold_in(jax.random.PRNGKey(seed), 1)  # the episode stream uses PRNGKey(seed)
    steps_per_wp = int(round(WAYPOINT_DT / cfg.ctrl_dt))
    t0 = time.time()
    key = jax.random.PRNGKey(seed)
    host_eps: list[dict] = []  # per uid (valid episode, pool order): trees, mask
    dropped = 0

    def fresh():
        nonlocal key, dropped
        key, k = jax.random.split(key)
        f, nv, valid = ro._fresh(k)
        nv = int(nv)
        dropped += refill - nv
        tr, mk, gl = jax.device_get((f.episode.forest.trees[:nv], f.episode.forest.mask[:nv], f.episode.goal[:nv]))
        host_eps.extend({"trees": tr[i], "mask": mk[i], "goal": gl[i]} for i in range(nv))
        return f, nv

    # the first ``batch`` valid episodes start the envs (uids 0..batch-1), the next ones fill the pool
    cap = 2 * refill
    got, n_got = [], 0
    while n_got < batch + refill:  # stops below batch + cap, so nothing generated is dropped
        g, ng = fresh()
        got.append(jax.tree_util.tree_map(lambda x: x[:ng], g))
        n_got += ng
    stack = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *got)
    s0 = jax.tree_util.tree_map(lambda x: x[:batch], stack)
    n_avail = n_got - batch
    pool = jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x[batch:], jnp.repeat(x[:1], cap - n_avail, 0)]), stack)
    carry = (s0, jnp.arange(batch, dtype=jnp.int32), jnp.int32(0), jnp.int32(n_avail), jnp.int32(batch))
    writer = _Collector(out, chunk_size, transform_refs, seed) if transform_refs else _ChunkWriter(out, chunk_size)
    open_rows: dict[int, list] = {}
    done_eps: dict[int, dict] = {}
    progress = np.zeros(0, np.int64)  # rows seen per uid (lower bound of its length until it ends)
    next_emit, total, n_episodes = 0, 0, 0
    outcomes = np.zeros(6, np.int64)
    stop_uid = np.iinfo(np.int32).max
    keys = ("obs", "action", "executed", "next_obs", "done", "reward", "terms", "pose", "t", "outcome")
    while total < n_transitions:
        carry, rec = ro._segment(carry, pool, jnp.int32(min(stop_uid, np.iinfo(np.int32).max)), noise_key)
        r = jax.device_get(rec)
        # env-major, time-ascending rows of live envs, grouped into runs of one episode
        alive = r["alive"].T
        flat = {k: np.swapaxes(r[k], 0, 1)[alive] for k in keys + ("uid",)}
        uid = flat["uid"]
        if len(uid):
            cut = np.flatnonzero(np.diff(uid)) + 1
            bounds = np.concatenate([[0], cut, [len(uid)]])
            top = int(uid.max()) + 1
            if top > len(progress):
                progress = np.concatenate([progress, np.zeros(top - len(progress), np.int64)])
            np.add.at(progress, uid, 1)
            for a, b in zip(bounds[:-1], bounds[1:]):
                u = int(uid[a])
                piece = {k: flat[k][a:b] for k in keys}
                if u < stop_uid:
                    open_rows.setdefault(u, []).append(piece)
                if piece["done"][-1]:
                    ps = open_rows.pop(u, None)
                    if ps is not None:
                        done_eps[u] = {k: np.concatenate([p[k] for p in ps]) for k in keys}
        # emit finished episodes in uid order
        while next_emit in done_eps and total < n_transitions:
            e = done_eps.pop(next_emit)
            take = min(len(e["t"]), n_transitions - total)
            wps = _waypoints(e["pose"], steps_per_wp)
            rows = {"obs": e["obs"], "action": e["action"], "executed": e["executed"], "next_obs": e["next_obs"], "done": e["done"],
                    "reward": e["reward"], "reward_terms": e["terms"], "waypoints": wps, "pose": e["pose"],
                    "goal": np.repeat(host_eps[next_emit]["goal"][None], len(e["t"]), 0),
                    "episode": np.full(len(e["t"]), next_emit, np.int64), "t": e["t"]}
            rows = {k: v[:take] for k, v in rows.items()}
            writer.add(rows, host_eps[next_emit]["trees"], host_eps[next_emit]["mask"])
            outcomes[int(e["outcome"][-1])] += 1
            total += take
            n_episodes += 1
            host_eps[next_emit] = None
            next_emit += 1
        # episodes past the first ones that already hold n_transitions rows are never needed
        csum = np.cumsum(progress)
        need = np.flatnonzero(csum >= n_transitions)
        if len(need):
            stop_uid = min(stop_uid, int(need[0]) + 1)
            for u in [u for u in open_rows if u >= stop_uid]:
                del open_rows[u]
        if total >= n_transitions:
            break
        # refill the pool when fewer than ``refill`` entries are left
        s_c, uid_c, ptr, n_av, nxt = carry
        ptr, n_av = int(ptr), int(n_av)
        if n_av - ptr < refill and int(nxt) < stop_uid:
            f, nv = fresh()
            pool, n_av = ro._merge(pool, jnp.int32(ptr), jnp.int32(n_av), f, jnp.int32(nv))
            carry = (s_c, uid_c, jnp.int32(0), n_av, nxt)
    writer.close()
    manifest = {
        "format": FORMAT, "n_transitions": int(total), "chunks": writer.chunks, "density": density, "seed": seed,
        "episodes": n_episodes, "dropped_invalid_episodes": dropped,
        "expert_outcomes": {k: int(v) for k, v in zip(["running", "success", "collision", "timeout", "fall", "invalid_action"], outcomes)},
        "reward_terms": list(REWARD_TERMS), "waypoints": {"n": WAYPOINTS, "dt_s": WAYPOINT_DT},
        "env_config": dataclasses.asdict(cfg), "expert_config": dataclasses.asdict(ecfg), "action_noise": list(noise),
        "batch": batch, "wall_s": time.time() - t0,
    }
    if layer_refs or transform_refs:
        manifest |= {"expert_layers": [{"name": n, "params": p} for n, p in layer_refs],
                     "transforms": [{"name": n, "params": p} for n, p in transform_refs]}
    if transform_refs:
        manifest |= {"n_transitions": sum(c["n"] for c in writer.chunks), "rows_generated": writer.rows_generated}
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
            got = sha256_file(f)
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

"""The paper's anchor table: a paradigm's training seeds as one program, each seed on two evaluation sets.

    python benchmarks/anchor_table.py PARADIGM [PARADIGM ...] [--seeds 3] [--scale paper|small|tiny]
        [--episodes 100] [--heldout-episodes 300] [--baseline] [--data DIR] [--budget-s N] [--envs N]
        [--filter collision-cone] [--body kinematic|go1]
    python benchmarks/anchor_table.py --projection [--results DIR] [--experiments 79]

PARADIGM: pil-control (DART-noised demonstrations, history 3, expert MAF 0.3), pil-trajectory, iql and
dagger (the same DART data), their -clean rows (clean demonstrations: pil-trajectory-clean, iql-clean,
dagger-clean), ppo and privileged-ppo (5·10⁸ env steps, 4096 envs per seed at paper scale),
pil-control-strafe-brake (the paper's design: PIL control on demonstrations regenerated with the example
strafe-and-brake expert-layer plugin) and pil-control-strafe-brake-vy (the same with DART noise on vy too).
Configurations are the lab's anchors (``navlab.lab.anchors``, what a card's ``anchor:<stream>`` parent
trains), with offline chunks of 10,000 updates at paper scale (one held-out evaluation per chunk,
patience 20, as ``paper_scale.py``) and PPO's envs raised to 4096.

Per paradigm: data generation (reused from ``--data DIR`` when an earlier run kept it) -> the seeds
0 … S−1 trained as ONE program (``navlab.sim.train.seeds.fit_seeds``; DAgger's seeds run one after
another, their aggregated datasets differ) -> each seed on the pinned sweep (``--episodes`` per
density, 100 = the cards' sweep) and on a held-out set (forest seed ``HELDOUT_SEED``,
``--heldout-episodes`` per density) -> mean ± sd of the composite, the bootstrap and t intervals
(``cards/stats.py``), per-density success, wall-clock split into datagen / setup / compile / train /
evaluate. ``--baseline`` also trains seed 0 alone (``fit``) in the same run: the S-seed / 1-seed wall
ratio (goal ≤ 1.5× BC / IQL / trajectory, ≤ 2× PPO). ``--filter NAME`` also evaluates every
trained seed, frozen, under a built-in inference-time filter (the paper's collision cone on the DAgger
student). ``--budget-s N`` stops a training program after
N seconds (every seed still running is cancelled; the record says so and how far it got), so a run
fits one device call. ``--body go1`` runs it all on the MJX Go1 under its frozen locomotion policy
(datagen, PPO's env, both evaluation sets). Writes ``results/anchor_<paradigm>[_go1][_<scale>]_<platform>.json``.

``--projection`` reads those records and prints the projected cost of the paper's ablation
(``--experiments`` 79 × 3 seeds at paper scale) from the measured per-paradigm costs.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.machine import machine  # noqa: E402

#: The held-out evaluation set's forest seed (the pinned sweep's is navlab.sim.sweep.EVAL_SEED).
HELDOUT_SEED = 20261215
#: The paper's composite per paradigm (its anchor table); DAgger has no row there.
PAPER = {"pil-control": 78.72, "pil-control-strafe-brake": 90.96, "pil-control-strafe-brake-vy": 90.96,
         "pil-trajectory": 63.39, "pil-trajectory-clean": 63.39, "iql": 62.98, "iql-clean": 62.98,
         "ppo": 83.0, "privileged-ppo": 85.83, "dagger": None, "dagger-clean": None}
#: paradigm -> (the lab's anchor stream, dataset overrides). The ``-clean`` rows train an anchor on clean
#: demonstrations instead of its DART-noised ones (the anchors' data before 2026-12-24).
_CLEAN = {"action_noise": (0.0, 0.0, 0.0)}
#: The paper's headline design: the strafe-and-brake layer on the expert, demonstrations regenerated. The
#: layer is the lab's example plugin (navlab/lab/examples/plugins/strafe_brake.py), loaded as a card's is.
_STRAFE_BRAKE = {"expert_layers": [{"name": "strafe-brake", "params": {"within": 1.0}}]}
#: The same with DART noise on vy too: the anchors' noise leaves vy at 0 because the built-in expert never
#: strafes, so with the layer the student's own lateral errors reach states no demonstration covers. The
#: anchors' DART_NOISE (navlab/lab/anchors.py) with vy 0.2, written out: this module imports navlab.lab
#: lazily so that --projection runs where only the numerical stack is installed.
_STRAFE_BRAKE_VY = {**_STRAFE_BRAKE, "action_noise": (0.3, 0.2, 0.5)}
EXAMPLE_PLUGINS = ROOT / "navlab" / "lab" / "examples" / "plugins"
PARADIGMS = {"pil-control": ("pil-control", {}), "pil-control-strafe-brake": ("pil-control", _STRAFE_BRAKE),
             "pil-control-strafe-brake-vy": ("pil-control", _STRAFE_BRAKE_VY),
             "pil-trajectory": ("pil-trajectory", {}),
             "pil-trajectory-clean": ("pil-trajectory", _CLEAN), "iql": ("iql", {}), "iql-clean": ("iql", _CLEAN),
             "ppo": ("ppo", {}), "privileged-ppo": ("ppo-privileged", {}), "dagger": ("dagger", {}),
             "dagger-clean": ("dagger", _CLEAN)}
#: the rows that are the lab's anchors as they are (what the ablation's projection counts)
LAB_ANCHORS = {p for p, (_, changes) in PARADIGMS.items() if not changes}
#: (paradigm, inference-time filter) -> the paper's composite of that design (its headline filter row)
PAPER_FILTERED = {("dagger", "collision-cone"): 92.43}
GOAL_RATIO = {"ppo": 2.0, "privileged-ppo": 2.0}  # others 1.5
OFFLINE_CHUNK = 10_000  # updates per chunk (one held-out evaluation each) at paper scale
PAPER_ENVS = 4096  # PPO envs per seed at paper scale (benchmarks/results/paper_ppo_gpu.json)
RESULTS = Path(__file__).parent / "results"


def _stats():
    """cards/stats.py, the statistics the cards use, loaded by path: importing the ``cards`` package
    would pull in its store (SQLite, signing), which a GPU machine with only the numerical stack lacks."""
    spec = importlib.util.spec_from_file_location("_cards_stats", ROOT / "cards" / "stats.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# --------------------------------------------------------------------------- configuration


def experiment(paradigm: str, scale: str, envs: int | None = None, steps: int | None = None,
               transitions: int | None = None, body: str = "kinematic"):
    """The lab's anchor ExperimentConfig of ``paradigm`` at ``scale``, with this benchmark's changes
    (``steps``: updates, or env steps for PPO; ``transitions``: the demonstrations' size; ``body``: the
    robot that drives, trains and is evaluated)."""
    from navlab.lab.anchors import anchor_config
    from navlab.lab.workspace import ONLINE

    stream, dataset_changes = PARADIGMS[paradigm]
    exp = anchor_config(stream, scale)
    trainer = dict(exp.trainer)
    if exp.paradigm in ONLINE:
        if envs or scale == "paper":
            trainer["num_envs"] = envs or PAPER_ENVS
        if steps:
            trainer["total_steps"] = steps
    else:
        if exp.paradigm != "dagger" and scale == "paper":
            trainer["steps_per_chunk"] = OFFLINE_CHUNK
        if steps:
            trainer["steps"] = steps
            trainer["warmup_steps"] = min(trainer.get("warmup_steps", steps // 10), steps // 10)
    if transitions:
        dataset_changes = {**dataset_changes, "transitions": transitions}
    return exp.model_copy(update={"trainer": trainer, "body": body,
                                  "dataset": exp.dataset.model_copy(update=dataset_changes)})


def data_name(exp) -> str:
    """A dataset's folder name under ``--data`` (the generation options; paper_scale.py's naming)."""
    from navlab.lab.trainers import plugin_refs

    ds = exp.dataset
    noise = tuple(float(x) for x in ds.action_noise)
    layers = "".join(f"_{n}" + "".join(f"-{k}{v}" for k, v in sorted(p.items()))
                     for n, p in plugin_refs(ds.expert_layers))
    return f"{exp.body}_n{ds.transitions}_maf{ds.maf}_noise{'-'.join(map(str, noise))}{layers}"


def load_expert_layers(refs: list[tuple[str, dict]]) -> None:
    """Load the example plugin of each expert layer (``strafe-brake`` -> ``strafe_brake.py``) the way a
    generate-data job loads a card's plugins (``components.load_file``, then ``trainers.install_plugins``),
    outside the lab's jail: the files are the project's own examples, not agent-written code."""
    from navlab.lab import components
    from navlab.lab.trainers import install_plugins

    for name, _ in refs:
        path = EXAMPLE_PLUGINS / f"{name.replace('-', '_')}.py"
        if not path.exists():
            raise SystemExit(f"expert layer {name!r}: no example plugin {path.relative_to(ROOT)}")
        components.load_file(path, f"nodrift_plugins.examples.{path.stem}", f"example {path.name}",
                              f"example plugin {path.name}")
    install_plugins()


_DATA: dict[str, dict] = {}  # datasets loaded in this process, by name (paradigms of one run share them)


def expert_data(exp, data_dir: str | None, tmp: str, gen_batch: int, record: dict) -> dict:
    """The paradigm's demonstrations: loaded, reused from ``data_dir`` or generated; cost in ``record``."""
    from navlab.lab.trainers import plugin_refs
    from navlab.sim.config import default_config, default_expert_config
    from navlab.sim.datasets import generate_expert_dataset, load_dataset, load_manifest

    name = data_name(exp)
    where = Path(data_dir or tmp) / name
    ds = exp.dataset
    layers = plugin_refs(ds.expert_layers)
    record["dataset"] = {"name": name, "transitions": ds.transitions, "maf": ds.maf,
                         "action_noise": list(ds.action_noise), "seed": ds.seed,
                         "expert_layers": [{"name": n, "params": p} for n, p in layers]}
    t = time.perf_counter()
    if (where / "manifest.json").exists():
        manifest = load_manifest(where)
        record["datagen_s"], record["datagen_reused"] = 0.0, True
    else:
        if layers:
            load_expert_layers(layers)
        manifest = generate_expert_dataset(
            ds.transitions, where, batch=gen_batch, chunk_size=1_000_000, seed=ds.seed,
            expert_config=default_expert_config().replace(maf=ds.maf), action_noise=tuple(ds.action_noise),
            env_config=default_config().replace(body=exp.body), expert_layers=layers)
        record["datagen_s"], record["datagen_reused"] = time.perf_counter() - t, False
    # what generating it cost when it was made (the projection counts it even when reused)
    record["datagen_measured_s"] = manifest.get("wall_s") or record["datagen_s"]
    record["expert_outcomes"] = manifest.get("expert_outcomes")
    if name not in _DATA:
        t = time.perf_counter()
        _DATA[name] = load_dataset(where)
        record["load_s"] = time.perf_counter() - t
    return _DATA[name]


# --------------------------------------------------------------------------- training


class Clock:
    """A progress callback that times the chunks and stops the run past a budget."""

    def __init__(self, budget_s: float | None):
        self.budget_s, self.elapsed, self.last = budget_s, [], None

    def __call__(self, report) -> bool:
        self.elapsed.append(report.elapsed_s)
        self.last = report
        return self.budget_s is not None and report.elapsed_s > self.budget_s

    def split(self, wall_s: float) -> dict:
        """compile ≈ the first chunk's time less a typical chunk's (the first call compiles); train = the rest."""
        steps = [b - a for a, b in zip(self.elapsed, self.elapsed[1:])]
        typical = sorted(steps)[len(steps) // 2] if steps else 0.0
        compile_s = max(self.elapsed[0] - typical, 0.0) if self.elapsed else 0.0
        return {"compile_s": compile_s, "train_s": wall_s - compile_s, "chunks": len(self.elapsed),
                "chunk_s": typical}


def build_trainer(exp, cfg, data):
    from navlab.lab.trainers import online_env_config, trainer_module
    from navlab.lab.workspace import ONLINE

    module = trainer_module(exp.paradigm)
    if exp.paradigm in ONLINE:
        return module.make_trainer(cfg, env_config=online_env_config(exp))
    return module.make_trainer(cfg, data)


def train(exp, cfg, data, seeds: list[int], budget_s: float | None, alone: bool = False) -> tuple[list, dict]:
    """Train ``seeds`` as one program (``alone``: the single seed through ``fit``); (results, timing)."""
    import jax

    from navlab.sim.train.common import fit
    from navlab.sim.train.seeds import fit_seeds

    t = time.perf_counter()
    trainer = build_trainer(exp, cfg, data)
    keys = [jax.random.PRNGKey(s) for s in seeds]
    clock = Clock(budget_s)
    t_fit = time.perf_counter()
    results = [fit(trainer, keys[0], progress=clock)] if alone else fit_seeds(trainer, keys, progress=clock)
    jax.block_until_ready(jax.tree_util.tree_leaves(results[-1].params))
    end = time.perf_counter()
    # fit_s: init + compile + train, what S seeds cost over one (setup, the data's upload, is the same for both)
    timing = {"setup_s": t_fit - t, **clock.split(results[0].wall_s), "fit_s": end - t_fit, "wall_s": end - t,
              "budget_stopped": any(r.stop_reason == "cancelled" for r in results),
              "samples_per_step": trainer.samples_per_step}
    return results, timing


def train_dagger(exp, cfg, data, seeds: list[int]) -> tuple[list, dict]:
    """DAgger's seeds one after another (each seed's rollouts grow its own dataset)."""
    import jax

    from navlab.lab.trainers import online_env_config, plugin_refs
    from navlab.sim.train.dagger import run_dagger

    env_config = online_env_config(exp)
    out, walls = [], []
    for s in seeds:
        t = time.perf_counter()
        res = run_dagger(cfg, data, jax.random.PRNGKey(s), env_config=env_config, max_steps=env_config.episode_steps,
                         expert_layers=plugin_refs(exp.dataset.expert_layers))
        walls.append(time.perf_counter() - t)
        out.append(res)
    return out, {"setup_s": 0.0, "compile_s": None, "train_s": sum(walls), "fit_s": sum(walls), "wall_s": sum(walls),
                 "per_seed_wall_s": walls, "seeds_mode": "sequential", "budget_stopped": False}


# --------------------------------------------------------------------------- evaluation and statistics


def evaluate_seed(policy_fn, params, body: str, episodes: int, heldout_episodes: int) -> dict:
    from navlab.sim.evaluation import evaluate

    out = {}
    for name, kw in (("pinned", {"episodes": episodes}), ("heldout", {"episodes": heldout_episodes,
                                                                       "seed": HELDOUT_SEED})):
        t = time.perf_counter()
        r = evaluate(policy_fn, params, body=body, **kw)
        out[name] = {"composite": r.composite, "eval_s": time.perf_counter() - t, "episodes": kw["episodes"],
                     "eval_hash": r.eval_hash, "forests_hash": r.forests_hash,
                     **r.rates("success", "collision", "timeout")}
    return out


def summarise(evals: list[dict], which: str) -> dict:
    """Mean ± sd over seeds, bootstrap and t 95 % intervals, mean per-density success of one evaluation set."""
    import numpy as np

    stats = _stats()
    dens = [str(d) for d in stats.DENSITIES]
    n = np.array([[e[which]["episodes"]] * len(dens) for e in evals])
    k = np.rint(np.array([[e[which]["success"][d] for d in dens] for e in evals]) * n)
    s = stats.summarize(k, n)
    per_seed = s["per_seed"]
    return {"mean": s["mean"], "sd": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None,
            "per_seed": per_seed, "bootstrap_ci": s["bootstrap_ci"], "t_ci": s["t_ci"],
            "success": {d: float(np.mean([e[which]["success"][d] for e in evals])) for d in dens},
            "episodes_per_density": int(n[0, 0])}


def evaluate_filtered(exp, cfg, params: list, args) -> dict:
    """Each trained seed, frozen, under the built-in filter ``args.filter`` (appended to the anchor's own
    filters), on both evaluation sets: what a card of the inference-time class on this anchor reports."""
    from navlab.lab.trainers import make_policy
    from navlab.lab.workspace import FilterSpec

    filtered = exp.model_copy(update={"filters": [*exp.filters, FilterSpec(name=args.filter)]})
    policy_fn, t = make_policy(filtered, cfg), time.perf_counter()
    evals = [evaluate_seed(policy_fn, p, exp.body, args.episodes, args.heldout_episodes) for p in params]
    return {"filter": args.filter, "paper": PAPER_FILTERED.get((exp.paradigm, args.filter)),
            "evaluate_s": time.perf_counter() - t, "per_seed": evals,
            "pinned": summarise(evals, "pinned"), "heldout": summarise(evals, "heldout")}


def _overlap(a, b) -> bool | None:
    return None if a is None or b is None else bool(a[0] <= b[1] and b[0] <= a[1])


# --------------------------------------------------------------------------- one paradigm


def run_paradigm(paradigm: str, args, tmp: str, save=lambda record: None) -> dict:
    """One paradigm's record; ``save(record)`` is called once the seeds are evaluated (so a call cut short
    during the baseline keeps them) and again at the end."""
    from navlab.lab.trainers import make_policy, trainer_config
    from navlab.lab.workspace import ONLINE, WITH_DATASET

    exp = experiment(paradigm, args.scale, args.envs, args.steps, args.transitions, args.body)
    cfg = trainer_config(exp)
    seeds = list(range(args.seeds))
    record = {"paradigm": paradigm, "body": exp.body, "stream": exp.stream, "scale": args.scale, "seeds": seeds,
              "trainer": dict(exp.trainer), "paper": PAPER[paradigm], "budget_s": args.budget_s}
    data = None
    if exp.paradigm in WITH_DATASET:
        from navlab.lab.trainers import offline_data

        data = offline_data(exp, expert_data(exp, args.data, tmp, args.gen_batch, record))
    else:
        record["datagen_s"] = record["datagen_measured_s"] = 0.0
    print(f"[{paradigm}] training {len(seeds)} seeds", flush=True)
    if exp.paradigm == "dagger":
        results, timing = train_dagger(exp, cfg, data, seeds)
        params = [r.params for r in results]
        record["rounds"] = [r.rounds for r in results]
    else:
        results, timing = train(exp, cfg, data, seeds, args.budget_s)
        params = [r.params for r in results]
        record["planned_steps"] = cfg.loop.n_chunks * cfg.loop.steps_per_chunk  # trainer steps, as runs' steps
        record["runs"] = [{"seed": s, "steps": r.steps, "best_step": r.best_step, "stop_reason": r.stop_reason,
                           "best_val_loss": r.best_val_loss} for s, r in zip(seeds, results)]
        if exp.paradigm in ONLINE:
            spi = timing["samples_per_step"]
            record["env_steps_per_seed"] = [r.steps * spi for r in results]
            record["env_steps_per_s"] = sum(record["env_steps_per_seed"]) / max(timing["train_s"], 1e-9)
    record["timing"] = timing
    compiled = f"compile {timing['compile_s']:.1f} s" if timing["compile_s"] is not None else "seeds one after another"
    print(f"[{paradigm}] trained in {timing['wall_s']:.1f} s ({compiled})"
          + (" — stopped by --budget-s" if timing["budget_stopped"] else ""), flush=True)
    policy_fn = make_policy(exp, cfg)
    t = time.perf_counter()
    evals = [evaluate_seed(policy_fn, p, exp.body, args.episodes, args.heldout_episodes) for p in params]
    record["evaluate_s"] = time.perf_counter() - t
    record["per_seed"] = evals
    record["pinned"], record["heldout"] = summarise(evals, "pinned"), summarise(evals, "heldout")
    record["sets_agree"] = _overlap(record["pinned"]["bootstrap_ci"], record["heldout"]["bootstrap_ci"])
    if args.filter:  # the same frozen seeds under an inference-time filter: a design of its own class
        record["filtered"] = evaluate_filtered(exp, cfg, params, args)
    record["machine"] = machine()
    if args.baseline:
        save(record)
        if exp.paradigm == "dagger":  # sequential seeds: the first seed's wall is the one-seed cost
            walls = timing["per_seed_wall_s"]
            record["baseline"] = {"wall_s": walls[0], "wall_ratio": sum(walls) / walls[0], "note": "DAgger's seeds "
                                  "run one after another; the ratio is the seeds' total over seed 0's"}
        else:
            budget = args.baseline_budget_s if args.baseline_budget_s is not None else args.budget_s
            one, t1 = train(exp, cfg, data, seeds[:1], budget, alone=True)
            r1 = one[0]
            record["baseline"] = {
                **t1, "steps": r1.steps, "stop_reason": r1.stop_reason, "best_step": r1.best_step,
                # init + compile + train of S seeds over one seed's
                "wall_ratio": timing["fit_s"] / t1["fit_s"],
                # the cost of one chunk, S seeds vs one: the ratio without the seeds' different stop steps
                "chunk_cost_ratio": timing["chunk_s"] / t1["chunk_s"] if t1["chunk_s"] else None,
                "train_ratio_per_step": (timing["train_s"] / max(results[0].steps, 1) if exp.paradigm in ONLINE
                                         else timing["train_s"] / max(max(r.steps for r in results), 1))
                / (t1["train_s"] / max(r1.steps, 1)),
                "same_as_seed0": r1.steps == results[0].steps and r1.best_step == results[0].best_step,
                "goal_ratio": GOAL_RATIO.get(paradigm, 1.5)}
    save(record)
    return record


# --------------------------------------------------------------------------- output


def _ci(c) -> str:
    return f"[{c[0]:.1f}, {c[1]:.1f}]" if c else "—"


def _ms(s: dict) -> str:
    return f"{s['mean']:.1f} ± {s['sd']:.1f}" if s["sd"] is not None else f"{s['mean']:.1f}"


def _succ(s: dict) -> str:
    return " ".join(f"{v:.2f}".lstrip("0") or "0" for v in s["success"].values())


def row_name(r: dict) -> str:
    """A record's row: its paradigm, and the body where it is not the kinematic one."""
    body = r.get("body", "kinematic")
    return r["paradigm"] + ("" if body == "kinematic" else f" ({body})")


def print_table(records: list[dict]) -> None:
    print("\n| paradigm | seeds | composite (pinned) | bootstrap CI | held-out | held-out CI | paper | success "
          ".01 .02 .04 .08 .12 .16 | datagen / compile / train / eval s | S/1 wall |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in records:
        p, h, tm = r["pinned"], r["heldout"], r["timing"]
        b = r.get("baseline")
        # per chunk is the fair figure when --budget-s stopped either program (the wall counts both compiles)
        per_chunk = f"per chunk {b['chunk_cost_ratio']:.2f}×, " if b and b.get("chunk_cost_ratio") else ""
        ratio = f"{per_chunk}wall {b['wall_ratio']:.2f}× (goal ≤ {b.get('goal_ratio', 1.5)}×)" if b else "—"
        compile_s = f"{tm['compile_s']:.0f}" if tm.get("compile_s") is not None else "—"
        paper = f"{r['paper']:.2f}" if r["paper"] is not None else "—"
        print(f"| {row_name(r)} | {len(r['seeds'])} | {_ms(p)} | {_ci(p['bootstrap_ci'])} | {_ms(h)} | "
              f"{_ci(h['bootstrap_ci'])} | {paper} | {_succ(p)} | {r['datagen_measured_s']:.0f} / {compile_s} / "
              f"{tm['train_s']:.0f} / {r['evaluate_s']:.0f} | {ratio} |")
        f = r.get("filtered")
        if f:
            fp, fh = f["pinned"], f["heldout"]
            fpaper = f"{f['paper']:.2f}" if f["paper"] is not None else "—"
            print(f"| {row_name(r)} + {f['filter']} (frozen) | {len(r['seeds'])} | {_ms(fp)} | "
                  f"{_ci(fp['bootstrap_ci'])} | {_ms(fh)} | {_ci(fh['bootstrap_ci'])} | {fpaper} | {_succ(fp)} | "
                  f"— / — / — / {f['evaluate_s']:.0f} | — |")
        if tm.get("budget_stopped"):
            print(f"  ({row_name(r)}: training stopped by --budget-s {r['budget_s']} after "
                  f"{[x['steps'] for x in r['runs']]} steps per seed)")
        if r.get("sets_agree") is False:
            print(f"  ({row_name(r)}: the pinned and held-out intervals do not overlap)")


def result_path(out: Path, paradigm: str, scale: str, platform: str, body: str = "kinematic") -> Path:
    parts = [paradigm] + ([body] if body != "kinematic" else []) + ([scale] if scale != "paper" else [])
    return out / f"anchor_{'_'.join(parts)}_{platform}.json"


# --------------------------------------------------------------------------- projection


def seeds_cost(r: dict) -> dict:
    """Seconds of one experiment of ``r``'s paradigm with its seeds (training extrapolated to the full step
    count when --budget-s stopped it): {datagen, setup, compile, train, evaluate, total}."""
    tm = r["timing"]
    train_s = tm["train_s"]
    if tm.get("budget_stopped") and r.get("runs") and r.get("planned_steps"):
        train_s *= r["planned_steps"] / max(max(x["steps"] for x in r["runs"]), 1)
    parts = {"datagen": r.get("datagen_measured_s") or 0.0, "setup": tm.get("setup_s") or 0.0,
             "compile": tm.get("compile_s") or 0.0, "train": train_s, "evaluate": r["evaluate_s"]}
    return {**parts, "total": sum(parts.values())}


def projection(results: Path, experiments: int, scale: str = "paper") -> dict:
    records = [json.loads(p.read_text()) for p in sorted(results.glob("anchor_*.json"))]
    records = [r for r in records if r.get("scale") == scale and r["paradigm"] in LAB_ANCHORS
               and r.get("body", "kinematic") == "kinematic"]
    if not records:
        raise SystemExit(f"no {scale}-scale anchor_*.json in {results}; run benchmarks/anchor_table.py PARADIGM first")
    costs = {r["paradigm"]: {**seeds_cost(r), "seeds": len(r["seeds"]), "device": r["machine"]["device"]}
             for r in records}
    mean_total = sum(c["total"] for c in costs.values()) / len(costs)
    no_datagen = sum(c["total"] - c["datagen"] for c in costs.values()) / len(costs)
    parts = ("datagen", "setup", "compile", "train", "evaluate")
    share = {k: sum(c[k] for c in costs.values()) / sum(c["total"] for c in costs.values()) for k in parts}
    out = {"experiments": experiments, "per_paradigm": costs, "where_the_time_goes": share,
           "even_mix_gpu_hours": experiments * mean_total / 3600,
           "even_mix_shared_data_gpu_hours": experiments * no_datagen / 3600,
           "all_of_one_paradigm_gpu_hours": {p: experiments * c["total"] / 3600 for p, c in costs.items()}}
    print(f"\nPer experiment (its seeds in one program), measured on {sorted({c['device'] for c in costs.values()})}:")
    print("| paradigm | seeds | datagen | setup | compile | train | evaluate | total s |")
    print("|---|---|---|---|---|---|---|---|")
    for p, c in costs.items():
        print(f"| {p} | {c['seeds']} | {c['datagen']:.0f} | {c['setup']:.0f} | {c['compile']:.0f} | {c['train']:.0f} | "
              f"{c['evaluate']:.0f} | {c['total']:.0f} |")
    print(f"\n{experiments} experiments × their seeds, an even mix of these paradigms: "
          f"{out['even_mix_gpu_hours']:.2f} GPU-hours ({out['even_mix_shared_data_gpu_hours']:.2f} when the "
          f"experiments share their demonstrations); all of one paradigm: "
          + ", ".join(f"{p} {h:.2f}" for p, h in out["all_of_one_paradigm_gpu_hours"].items()))
    print("where the time goes: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in share.items()))
    return out


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("paradigms", nargs="*", metavar="PARADIGM", help=", ".join(PARADIGMS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scale", choices=["paper", "small", "tiny"], default="paper")
    ap.add_argument("--episodes", type=int, default=100, help="pinned sweep, episodes per density (100 = the cards')")
    ap.add_argument("--heldout-episodes", type=int, default=300, help="held-out set, episodes per density")
    ap.add_argument("--baseline", action="store_true", help="also train seed 0 alone: the S-seed / 1-seed wall ratio")
    ap.add_argument("--budget-s", type=float, default=None, help="stop each training program after this many seconds")
    ap.add_argument("--baseline-budget-s", type=float, default=None, help="the baseline's budget (default --budget-s)")
    ap.add_argument("--body", choices=["kinematic", "go1"], default="kinematic",
                    help="the robot: go1 drives the MJX Go1 under its frozen locomotion policy")
    ap.add_argument("--envs", type=int, default=None, help="PPO envs per seed (paper scale: 4096)")
    ap.add_argument("--steps", type=int, default=None, help="training steps (updates; PPO: env steps), for smoke runs")
    ap.add_argument("--transitions", type=int, default=None, help="demonstrations to generate, for smoke runs")
    ap.add_argument("--data", default=None, help="keep / reuse generated datasets in this folder")
    ap.add_argument("--gen-batch", type=int, default=None, help="datagen envs (8192 at paper scale, 64 tiny)")
    ap.add_argument("--filter", default=None, help="also evaluate every trained seed under this built-in "
                    "inference-time filter (e.g. collision-cone on dagger)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--projection", action="store_true", help="print the ablation's projected cost from the records")
    ap.add_argument("--results", default=str(RESULTS), help="where --projection reads anchor_*.json")
    ap.add_argument("--experiments", type=int, default=79)
    args = ap.parse_args(argv)
    if args.projection:
        projection(Path(args.results), args.experiments, args.scale)
        return 0
    unknown = [p for p in args.paradigms if p not in PARADIGMS]
    if unknown or not args.paradigms:
        ap.error(f"paradigm(s) {unknown or 'none given'}: choose from {', '.join(PARADIGMS)}")
    if args.seeds < 1:
        ap.error("--seeds must be ≥ 1")
    if args.filter:
        from navlab.sim.filter_configs import FILTER_CONFIGS

        if args.filter not in FILTER_CONFIGS:
            ap.error(f"--filter {args.filter!r}: the built-in filters are {', '.join(FILTER_CONFIGS)}")
    args.gen_batch = args.gen_batch or (8192 if args.scale == "paper" else 64)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        for paradigm in args.paradigms:
            def save(record, paradigm=paradigm):
                path = result_path(out, paradigm, args.scale, record["machine"]["platform"], args.body)
                path.write_text(json.dumps(record, indent=1, default=str))
                print(f"[{paradigm}] wrote {path}", flush=True)

            records.append(run_paradigm(paradigm, args, tmp, save))
    print_table(records)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The experiment pipeline's job handlers: generate-data -> train -> evaluate (and diagnose).

Each runs in its own job process (see `navlab.lab.jobs`), reads its spec, reports progress and
registers its artefacts. Evaluation writes the seed's results into the card with provenance
(job id, checkpoint hash, evaluation hash): results reach a card only this way.

How a workspace's configuration becomes a trainer and a policy is `navlab.lab.trainers`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from navlab.lab.replicates import TOGETHER, seed_result, train_seeds, trains_together
from navlab.lab.trainers import (install_plugins, load_policy, offline_data, online_env_config, plugin_refs,
                                 policy_spec, trainer_config, trainer_module)
from navlab.lab.workspace import ONLINE, ExperimentConfig
from navlab.sim.errors import NavlabError


class FrozenCheckpointChanged(NavlabError):
    """An inference-time evaluation whose frozen checkpoint no longer hashes as at launch."""


def generate_data(ctx) -> dict:
    """Expert demonstrations for a dataset spec; an existing, verifying dataset is reused. A spec with
    expert layers or data transforms carries its card's workspace (so the worker jails the job): its
    plugins are loaded here and the dataset is written in the job's run directory, the only place a
    jailed job may write."""
    from navlab.lab import components
    from navlab.sim.datasets import generate_expert_dataset, load_manifest
    from navlab.sim.config import default_config, default_expert_config

    spec = ctx.spec
    layers, transforms = plugin_refs(spec.get("expert_layers", [])), plugin_refs(spec.get("transforms", []))
    if spec.get("workspace"):
        components.load_plugins(Path(spec["workspace"]), ctx.job.card_id or "workspace")
        install_plugins()
    out = ctx.run_dir / "dataset" if spec.get("workspace") else Path(spec["dataset_dir"])
    if (out / "manifest.json").exists():
        manifest = load_manifest(out)
        ctx.log.info("reusing dataset %s (%d transitions)", out, manifest["n_transitions"])
    else:
        ctx.progress(0.01, f"generating {spec['transitions']} expert transitions")
        manifest = generate_expert_dataset(int(spec["transitions"]), out, density=float(spec["density"]),
                                           seed=int(spec["seed"]), action_noise=tuple(spec.get("action_noise", (0, 0, 0))),
                                           env_config=default_config().replace(body=spec.get("body", "kinematic")),
                                           expert_config=default_expert_config().replace(maf=float(spec["maf"])),
                                           expert_layers=layers, transforms=transforms)
    ctx.artefact(out / "manifest.json", "dataset-manifest")
    ctx.progress(1.0, f"{manifest['n_transitions']} transitions")
    return {"dataset_dir": str(out), "n_transitions": manifest["n_transitions"],
            "expert_outcomes": manifest.get("expert_outcomes"), "wall_s": manifest.get("wall_s")}


def train(ctx) -> dict:
    """Train the card's configuration: one ``seed``, or several ``seeds`` as one program (see
    `navlab.lab.replicates`); each seed's best policy is saved with its hash."""
    import jax

    from navlab.lab import components
    from navlab.sim.datasets import load_dataset
    from navlab.sim.train.common import fit
    from navlab.sim.train.seeds import fit_seeds

    exp = ExperimentConfig.model_validate(ctx.spec["config"])
    seeds = train_seeds(ctx.spec)
    together = ctx.spec.get("seeds") is not None
    if not seeds or (together and not trains_together(exp)):
        raise NavlabError(f"a train job of paradigm {exp.paradigm!r} needs one 'seed' (several 'seeds' train "
                          f"together only for {', '.join(TOGETHER)}); its spec names {seeds or 'none'}")
    if ctx.spec.get("workspace"):
        components.load_plugins(Path(ctx.spec["workspace"]), ctx.spec.get("card_id") or "workspace")
    cfg = trainer_config(exp)
    if exp.paradigm == "dagger":
        return _train_dagger(ctx, exp, cfg, seeds[0])
    if exp.paradigm in ONLINE:  # no dataset: the trainer rolls out the environment itself
        trainer = trainer_module(exp.paradigm).make_trainer(cfg, env_config=online_env_config(exp))
    else:
        data_dir = ctx.result_of(ctx.spec["data_job"])["dataset_dir"]
        data = offline_data(exp, load_dataset(data_dir))
        trainer = trainer_module(exp.paradigm).make_trainer(cfg, data)

    def progress(report) -> bool:
        active = (f" ({int(report.metrics['seeds_active'])}/{len(seeds)} seeds training)" if together else "")
        ctx.progress(report.step / report.total_steps,
                     f"step {report.step}/{report.total_steps} loss {report.loss:.4g}"
                     + (f" val {report.val_loss:.4g}" if report.val_loss is not None else "") + active,
                     rate=report.samples_per_s)
        return False

    if not together:
        result = fit(trainer, jax.random.PRNGKey(seeds[0]), progress=progress, checkpoint_dir=ctx.run_dir / "state")
        return _saved_policy(ctx, exp, cfg, result, ctx.run_dir / "policy.npz")
    results = fit_seeds(trainer, [jax.random.PRNGKey(s) for s in seeds], progress=progress)
    per_seed = {str(s): _saved_policy(ctx, exp, cfg, r, ctx.run_dir / f"seed{s}" / "policy.npz")
                for s, r in zip(seeds, results, strict=True)}
    return {"seeds": seeds, "per_seed": per_seed, "wall_s": results[0].wall_s}


def _saved_policy(ctx, exp: ExperimentConfig, cfg, result, path: Path) -> dict:
    """One seed's best policy saved at ``path`` (an artefact) -> that seed's train result."""
    from navlab.sim.checkpoints import save_checkpoint
    from navlab.sim.train.common import aux_logs

    metrics = {"steps": result.steps, "best_step": result.best_step, "best_val_loss": result.best_val_loss,
               "stop_reason": result.stop_reason, "wall_s": result.wall_s, **aux_logs(result)}
    path.parent.mkdir(parents=True, exist_ok=True)
    digest = save_checkpoint(path, result.params, kind=exp.paradigm, network=policy_spec(exp, cfg), config=cfg,
                             metrics=metrics)
    ctx.artefact(path, "policy")
    return {"checkpoint": str(path), "checkpoint_hash": digest, **metrics}


def _train_dagger(ctx, exp: ExperimentConfig, cfg, seed: int) -> dict:
    """DAgger: BC on the data job's expert demonstrations, then ``cfg.rounds`` rounds of β-mixture
    rollouts on the card's (privileged) training env, relabelled by the expert and aggregated."""
    import time

    import jax

    from navlab.sim.checkpoints import save_checkpoint
    from navlab.sim.datasets import load_dataset
    from navlab.sim.train.dagger import run_dagger

    data = offline_data(exp, load_dataset(ctx.result_of(ctx.spec["data_job"])["dataset_dir"]))

    def progress(record) -> None:
        done = record["round"] + 2  # the initial fit, then one per round
        ctx.progress(done / (cfg.rounds + 1),
                     f"round {record['round']}/{cfg.rounds} rows {record['rows_total']}"
                     + (f" val {record['val_loss']:.4g}" if record["val_loss"] is not None else "")
                     + (f" rollout success {record['rollout_success']:.2f}" if record["rollout_success"] is not None
                        else ""))

    start = time.perf_counter()
    env_config = online_env_config(exp)
    # the relabelling expert is the demonstrations' one: with the card's expert layers
    result = run_dagger(cfg, data, jax.random.PRNGKey(seed), progress, env_config=env_config,
                        max_steps=env_config.episode_steps, expert_layers=plugin_refs(exp.dataset.expert_layers))
    path = ctx.run_dir / "policy.npz"
    last = result.rounds[-1]
    metrics = {"rounds": result.rounds,
               "rows_total": last["rows_total"], "final_val_loss": last["val_loss"], "stop_reason": "completed",
               "wall_s": time.perf_counter() - start}
    digest = save_checkpoint(path, result.params, kind=exp.paradigm, network=policy_spec(exp, cfg), config=cfg,
                             metrics=metrics)
    ctx.artefact(path, "policy")
    return {"checkpoint": str(path), "checkpoint_hash": digest, **metrics}


def evaluate(ctx) -> dict:
    """The six-density sweeps of a trained seed; the results go into the card with provenance: the report
    sweep's (forests no agent has seen, `navlab.lab.report_sweep`) with the search sweep's composite beside
    them, or, in a lab made before the report sweep, the search sweep's.

    A policy that needs plugin code is exported by a child process and evaluated from the artefact
    (`navlab.lab.policy_export`): this process never imports plugin code."""
    from navlab.lab import policy_export
    from navlab.sim.evaluation import evaluate as sweep

    exp = ExperimentConfig.model_validate(ctx.spec["config"])
    frozen = ctx.spec.get("frozen")
    checkpoint = (frozen["checkpoint"] if frozen else
                  seed_result(ctx.result_of(ctx.spec["train_job"]), ctx.spec.get("seed"))["checkpoint"])
    exported = policy_export.needs_export(exp, ctx.spec.get("workspace"))
    ctx.progress(0.05, "exporting the plugin policy" if exported else "compiling the evaluation sweep")
    try:
        if exported:
            policy_fn, params, export_hash, checkpoint_hash = _exported_policy(ctx, exp, checkpoint)
        else:
            (policy_fn, params, checkpoint_hash), export_hash = load_policy(exp, checkpoint), None
    except policy_export.PolicyExportError as exc:
        if not frozen:
            raise
        # The frozen card's own plugins are not loaded: only this card's plugins/ are (and jailed with it).
        raise policy_export.PolicyExportError(f"{exc}. If the frozen card {frozen['card']!r} was trained with "
                                              "plugins (an encoder, a head), copy its plugin files into this card's "
                                              "plugins/ and launch again") from None
    except NavlabError as exc:  # a file whose bytes fail its own hash, or gone
        if not frozen:
            raise
        raise FrozenCheckpointChanged(f"frozen checkpoint of card {frozen['card']!r} seed {frozen['seed']} cannot "
                                      f"be used: {exc}; no result was written") from None
    if frozen and checkpoint_hash != frozen["checkpoint_hash"]:
        raise FrozenCheckpointChanged(
            f"frozen checkpoint {checkpoint} (card {frozen['card']!r} seed {frozen['seed']}) now hashes to "
            f"{checkpoint_hash[:16]}…, not the {frozen['checkpoint_hash'][:16]}… recorded when the card was "
            "launched: the file changed; no result was written. Restore the file, or re-plan the card on another "
            "seed or a retrained checkpoint")
    episodes = int(ctx.spec.get("episodes", 100))
    result = sweep(policy_fn, params, episodes=episodes, body=exp.body)
    # The search sweep's episodes and outcomes are artefacts (agents may read them); the report sweep's
    # are never written anywhere: only the card's per-density counts show it.
    (ctx.run_dir / "evaluation.json").write_text(json.dumps(result.to_dict(), indent=1, sort_keys=True))
    np.save(ctx.run_dir / "outcomes.npy", result.outcomes)
    ctx.artefact(ctx.run_dir / "evaluation.json", "evaluation")
    ctx.artefact(ctx.run_dir / "outcomes.npy", "outcomes")
    extra = {"policy_export_hash": export_hash} if export_hash else {}
    extra |= {"unjailed": ctx.spec["unjailed"]} if ctx.spec.get("unjailed") else {}
    card_id = ctx.spec.get("card_id")
    recorded, sweeps = result, {}
    if card_id and ctx.report_seed is not None:  # a lab made before the report sweep stays on the search sweep
        ctx.progress(0.5, f"search composite {result.composite:.2f}; running the report sweep")
        recorded = sweep(policy_fn, params, episodes=episodes, body=exp.body, seed=ctx.report_seed)
        sweeps = {"sweep": "report", "report_forests_hash": recorded.forests_hash,
                  "search_composite": result.composite}
    if card_id:
        record_in_card(ctx, card_id, int(ctx.spec["seed"]), recorded, episodes, checkpoint_hash, frozen,
                       extra | sweeps, eval_hash=result.eval_hash)
    ctx.progress(1.0, f"composite {recorded.composite:.2f}"
                 + (f" (report sweep; search {result.composite:.2f})" if sweeps else ""))
    # The job's per-density rates are the search sweep's; the report sweep's are on the card only.
    return {"composite": recorded.composite, "per_density": result.to_dict()["per_density"],
            "eval_hash": result.eval_hash, "checkpoint_hash": checkpoint_hash, **extra, **sweeps}


def _exported_policy(ctx, exp: ExperimentConfig, checkpoint: str):
    """(policy_fn, params, export sha256, checkpoint sha256): the export child builds the policy with the
    plugins; the checkpoint's hash is verified here, not taken from the child."""
    from jax import export  # noqa: F401  # what this process runs after the child is imported before it
    from navlab.lab import policy_export
    from navlab.sim.checkpoints import verified_hash
    from navlab.sim.evaluation import evaluate  # noqa: F401

    policy_export.drop_run_dir_from_path(ctx.run_dir)
    checkpoint_hash = verified_hash(checkpoint)
    artefact = policy_export.export_in_child(ctx.run_dir / "policy-export", exp, workspace=ctx.spec.get("workspace"),
                                             checkpoint=checkpoint, label=ctx.spec.get("card_id") or "workspace")
    policy_fn, params, export_hash = policy_export.load_exported(artefact)
    ctx.artefact(artefact, "policy-export")
    ctx.log.info("evaluating the exported policy %s (sha256 %s)", artefact, export_hash)
    return policy_fn, params, export_hash, checkpoint_hash


def record_in_card(ctx, card_id: str, seed: int, result, episodes: int, checkpoint_hash: str,
                   frozen: dict | None = None, extra: dict | None = None, eval_hash: str | None = None) -> None:
    """`eval_hash`: the evaluation code and configuration's identity (the search sweep's, which the lab
    pinned; default `result`'s); the report sweep's forests are named by ``report_forests_hash``."""
    densities = []
    for density, rates in sorted(result.per_density.items()):
        n = int(rates.get("episodes", episodes))
        counts = {k: int(round(rates.get(k, 0.0) * n)) for k in ("success", "collision", "timeout", "fall")}
        # invalid_action (a NaN command) is a failure; the card has no column for it, so it counts as timeout.
        counts["timeout"] += n - sum(counts.values())
        densities.append({"density": float(density), "episodes": n, **counts})
    ctx.record_results(card_id, {"seed": seed, "densities": densities},
                       provenance={"job_id": ctx.job.id, "checkpoint_hash": checkpoint_hash,
                                   "eval_config_hash": eval_hash or result.eval_hash}
                       | ({"frozen_checkpoint": {"card_id": frozen["card"], "seed": frozen["seed"],
                                                 "checkpoint_hash": frozen["checkpoint_hash"]}} if frozen else {})
                       | (extra or {}))


def diagnose(ctx) -> dict:
    """A named diagnostic of a trained seed (see `navlab.lab.diagnostics`), with the promoted toolkit."""
    from navlab.lab.diagnostics import run_diagnostic
    from navlab.lab.toolkit import load_promoted

    return run_diagnostic(ctx, load_promoted(ctx.lab_root, ctx.toolkit))

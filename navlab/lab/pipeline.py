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

from navlab.lab.trainers import (load_policy, offline_data, online_env_config, policy_spec, trainer_config,
                                 trainer_module)
from navlab.lab.workspace import ONLINE, ExperimentConfig
from navlab.sim.errors import NavlabError


class FrozenCheckpointChanged(NavlabError):
    """An inference-time evaluation whose frozen checkpoint no longer hashes as at launch."""


def generate_data(ctx) -> dict:
    """Expert demonstrations for a dataset spec; an existing, verifying dataset is reused."""
    from navlab.sim.datasets import generate_expert_dataset, load_manifest
    from navlab.sim.config import default_config, default_expert_config

    spec = ctx.spec
    out = Path(spec["dataset_dir"])
    if (out / "manifest.json").exists():
        manifest = load_manifest(out)
        ctx.log.info("reusing dataset %s (%d transitions)", out, manifest["n_transitions"])
    else:
        ctx.progress(0.01, f"generating {spec['transitions']} expert transitions")
        manifest = generate_expert_dataset(int(spec["transitions"]), out, density=float(spec["density"]),
                                           seed=int(spec["seed"]), action_noise=tuple(spec.get("action_noise", (0, 0, 0))),
                                           env_config=default_config().replace(body=spec.get("body", "kinematic")),
                                           expert_config=default_expert_config().replace(maf=float(spec["maf"])))
    ctx.artefact(out / "manifest.json", "dataset-manifest")
    ctx.progress(1.0, f"{manifest['n_transitions']} transitions")
    return {"dataset_dir": str(out), "n_transitions": manifest["n_transitions"],
            "expert_outcomes": manifest.get("expert_outcomes"), "wall_s": manifest.get("wall_s")}


def train(ctx) -> dict:
    """Train one seed of the card's configuration; the best policy is saved with its hash."""
    import jax

    from navlab.lab import components
    from navlab.sim.checkpoints import save_checkpoint
    from navlab.sim.datasets import load_dataset
    from navlab.sim.train.common import aux_logs, fit

    exp = ExperimentConfig.model_validate(ctx.spec["config"])
    seed = int(ctx.spec["seed"])
    if ctx.spec.get("workspace"):
        components.load_plugins(Path(ctx.spec["workspace"]), ctx.spec.get("card_id") or "workspace")
    cfg = trainer_config(exp)
    if exp.paradigm == "dagger":
        return _train_dagger(ctx, exp, cfg, seed)
    if exp.paradigm in ONLINE:  # no dataset: the trainer rolls out the environment itself
        trainer = trainer_module(exp.paradigm).make_trainer(cfg, env_config=online_env_config(exp))
    else:
        data_dir = ctx.result_of(ctx.spec["data_job"])["dataset_dir"]
        data = offline_data(exp, load_dataset(data_dir))
        trainer = trainer_module(exp.paradigm).make_trainer(cfg, data)

    def progress(report) -> bool:
        ctx.progress(report.step / report.total_steps,
                     f"step {report.step}/{report.total_steps} loss {report.loss:.4g}"
                     + (f" val {report.val_loss:.4g}" if report.val_loss is not None else ""),
                     rate=report.samples_per_s)
        return False

    result = fit(trainer, jax.random.PRNGKey(seed), progress=progress, checkpoint_dir=ctx.run_dir / "state")
    path = ctx.run_dir / "policy.npz"
    metrics = {"steps": result.steps, "best_step": result.best_step, "best_val_loss": result.best_val_loss,
               "stop_reason": result.stop_reason, "wall_s": result.wall_s, **aux_logs(result)}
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
    result = run_dagger(cfg, data, jax.random.PRNGKey(seed), progress, env_config=env_config,
                        max_steps=env_config.episode_steps)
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
    """The pinned six-density sweep of a trained seed; the results go into the card with provenance."""
    from navlab.sim.evaluation import evaluate as sweep

    exp = ExperimentConfig.model_validate(ctx.spec["config"])
    frozen = ctx.spec.get("frozen")
    checkpoint = frozen["checkpoint"] if frozen else ctx.result_of(ctx.spec["train_job"])["checkpoint"]
    ctx.progress(0.05, "compiling the evaluation sweep")
    try:
        policy_fn, params, checkpoint_hash = load_policy(exp, checkpoint)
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
    (ctx.run_dir / "evaluation.json").write_text(json.dumps(result.to_dict(), indent=1, sort_keys=True))
    np.save(ctx.run_dir / "outcomes.npy", result.outcomes)
    ctx.artefact(ctx.run_dir / "evaluation.json", "evaluation")
    ctx.artefact(ctx.run_dir / "outcomes.npy", "outcomes")
    card_id = ctx.spec.get("card_id")
    if card_id:
        record_in_card(ctx, card_id, int(ctx.spec["seed"]), result, episodes, checkpoint_hash, frozen)
    ctx.progress(1.0, f"composite {result.composite:.2f}")
    return {"composite": result.composite, "per_density": result.to_dict()["per_density"],
            "eval_hash": result.eval_hash, "checkpoint_hash": checkpoint_hash}


def record_in_card(ctx, card_id: str, seed: int, result, episodes: int, checkpoint_hash: str,
                   frozen: dict | None = None) -> None:
    densities = []
    for density, rates in sorted(result.per_density.items()):
        n = int(rates.get("episodes", episodes))
        counts = {k: int(round(rates.get(k, 0.0) * n)) for k in ("success", "collision", "timeout", "fall")}
        # invalid_action (a NaN command) is a failure; the card has no column for it, so it counts as timeout.
        counts["timeout"] += n - sum(counts.values())
        densities.append({"density": float(density), "episodes": n, **counts})
    ctx.record_results(card_id, {"seed": seed, "densities": densities},
                       provenance={"job_id": ctx.job.id, "checkpoint_hash": checkpoint_hash,
                                   "eval_config_hash": result.eval_hash}
                       | ({"frozen_checkpoint": {"card_id": frozen["card"], "seed": frozen["seed"],
                                                 "checkpoint_hash": frozen["checkpoint_hash"]}} if frozen else {}))


def diagnose(ctx) -> dict:
    """A named diagnostic of a trained seed (see `navlab.lab.diagnostics`), with the promoted toolkit."""
    from navlab.lab.diagnostics import run_diagnostic
    from navlab.lab.toolkit import load_promoted

    return run_diagnostic(ctx, load_promoted(ctx.lab_root, ctx.toolkit))

"""The experiment pipeline's job handlers: generate-data -> train -> evaluate (and diagnose).

Each runs in its own job process (see `navlab.lab.jobs`), reads its spec, reports progress and
registers its artefacts. Evaluation writes the seed's results into the card with provenance
(job id, checkpoint hash, evaluation hash): results reach a card only this way.

Paradigms map to trainer modules; a workspace's ``trainer`` table overrides the trainer's
defaults by field name (``steps``, ``steps_per_chunk`` and ``patience`` set its loop), and its
``network`` sets the policy network's hidden sizes, encoder and head. IQL keeps the paper's own
networks (actor 2 x 256, critics 3 x 256) and learns from the appendix-B reward, computed from the
dataset's goal distances and the expert's waypoints. The online paradigms (``ppo``,
``ppo-privileged``) need no dataset: their ``trainer`` keys are PPOConfig fields (``total_steps``
counts environment steps, ``num_envs``), ``network`` sets the actor and ``reward`` the term scales.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from navlab.lab.workspace import ExperimentConfig

TRAINERS = {"pil-control": "navlab.sim.train.bc", "pil-trajectory": "navlab.sim.train.trajectory", "iql": "navlab.sim.train.iql",
            "ppo": "navlab.sim.train.ppo", "ppo-privileged": "navlab.sim.train.ppo"}
ONLINE = ("ppo", "ppo-privileged")
LOOP_KEYS = {"steps": "total_steps", "steps_per_chunk": "steps_per_chunk", "patience": "patience"}


class PipelineError(Exception):
    """A job spec the pipeline cannot run."""


# -- configuration -------------------------------------------------------------------------------


def trainer_module(paradigm: str):
    if paradigm not in TRAINERS:
        raise PipelineError(f"paradigm {paradigm!r} has no trainer here; paradigms: {', '.join(TRAINERS)}")
    return importlib.import_module(TRAINERS[paradigm])


def _override(cfg, overrides: dict[str, Any], changes: dict[str, Any], paradigm: str, extra_valid: list[str]):
    fields = {f.name for f in dataclasses.fields(cfg)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise PipelineError(f"trainer keys {unknown} are not fields of the {paradigm} trainer; valid: "
                            f"{sorted(fields - {'loop', 'network', 'networks', 'policy', 'value', 'rewards'}) + extra_valid}")
    for key, value in overrides.items():
        current = getattr(cfg, key)
        changes[key] = tuple(value) if isinstance(current, tuple) else type(current)(value) \
            if isinstance(current, (int, float)) and not isinstance(current, bool) else value
    return dataclasses.replace(cfg, **changes)


def online_trainer_config(exp: ExperimentConfig):
    """PPO's config for a workspace: ``trainer`` keys are PPOConfig fields (``total_steps`` in env
    steps, ``num_envs``, ...); ``network`` sets the actor's hidden sizes and encoder (the critic keeps
    its own); ``reward`` sets reward-term scales by name."""
    from navlab.sim.train import ppo

    cfg = ppo.default_config(privileged=exp.paradigm == "ppo-privileged")
    changes: dict[str, Any] = {"policy": dataclasses.replace(cfg.policy, hidden=tuple(exp.network.hidden),
                                                             encoder=exp.network.encoder)}
    if exp.reward:
        valid = {f.name for f in dataclasses.fields(cfg.rewards)}
        bad = sorted(set(exp.reward) - valid)
        if bad:
            raise PipelineError(f"reward terms {bad} are unknown; PPO's terms: {sorted(valid)}")
        changes["rewards"] = dataclasses.replace(cfg.rewards, **{k: float(v) for k, v in exp.reward.items()})
    return _override(cfg, dict(exp.trainer), changes, exp.paradigm, []).validate()


def trainer_config(exp: ExperimentConfig):
    """The paradigm's default config with the workspace's overrides applied (unknown keys refused)."""
    if exp.paradigm in ONLINE:
        return online_trainer_config(exp)
    module = trainer_module(exp.paradigm)
    cfg = module.default_config()
    overrides = dict(exp.trainer)
    loop = cfg.loop
    for key, field in LOOP_KEYS.items():
        if key in overrides:
            loop = dataclasses.replace(loop, **{field: int(overrides.pop(key))})
    if loop.steps_per_chunk > loop.total_steps:
        loop = dataclasses.replace(loop, steps_per_chunk=loop.total_steps)
    changes: dict[str, Any] = {"loop": loop}
    if hasattr(cfg, "network"):
        changes["network"] = dataclasses.replace(cfg.network, hidden=tuple(exp.network.hidden),
                                                 encoder=exp.network.encoder, history=exp.network.history,
                                                 head=cfg.network.head if exp.paradigm == "pil-trajectory"
                                                 else exp.network.head)
    return _override(cfg, overrides, changes, exp.paradigm, sorted(LOOP_KEYS))


def policy_spec(exp: ExperimentConfig, cfg):
    if exp.paradigm in ONLINE:
        return cfg.policy
    return cfg.networks.actor if exp.paradigm == "iql" else cfg.network


def make_policy(exp: ExperimentConfig, cfg):
    """policy_fn(params, obs) -> command for the paradigm, wrapped by the configured filters in order."""
    module = trainer_module(exp.paradigm)
    if exp.paradigm == "pil-trajectory":
        policy = module.make_policy_fn(cfg.network, cfg.pure_pursuit)
    elif exp.paradigm == "iql":
        policy = module.make_policy_fn(cfg.networks.actor)
    elif exp.paradigm in ONLINE:
        policy = module.make_policy_fn(cfg.policy)
    else:
        policy = module.make_policy_fn(cfg.network, cfg.categorical_mode)
    if exp.filters:
        from navlab.sim.filters import load_filter

        for spec in exp.filters:
            policy = load_filter(spec.name, spec.params or None).wrap(policy)
    return policy


def online_env_config(exp: ExperimentConfig):
    """The training environment of an online paradigm: navlab's default at density 0.04, the card's
    body and its ``env`` overrides."""
    from navlab.sim.config import default_config

    env = default_config().replace(body=exp.body)
    return env.replace(**exp.env) if exp.env else env


def offline_data(exp: ExperimentConfig, data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays the trainer reads; IQL gets the appendix-B reward terms instead of the PPO reward."""
    if exp.paradigm == "iql":
        from navlab.sim.train.iql import from_expert_dataset

        return from_expert_dataset(data)
    keys = {"pil-control": ["obs", "action"], "pil-trajectory": ["obs", "waypoints"]}[exp.paradigm]
    return {k: data[k] for k in keys}


# -- handlers ------------------------------------------------------------------------------------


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


def _job_result(ctx, job_id: str) -> dict:
    job = ctx.queue.get(job_id)
    if job.state != "succeeded" or not job.result:
        raise PipelineError(f"job {job_id} is {job.state}; this job needs its result")
    return job.result


def train(ctx) -> dict:
    """Train one seed of the card's configuration; the best policy is saved with its hash."""
    import jax

    from navlab.lab import components
    from navlab.sim.checkpoints import save_checkpoint
    from navlab.sim.datasets import load_dataset
    from navlab.sim.train.common import fit

    exp = ExperimentConfig.model_validate(ctx.spec["config"])
    seed = int(ctx.spec["seed"])
    if ctx.spec.get("workspace"):
        components.load_plugins(Path(ctx.spec["workspace"]), ctx.spec.get("card_id") or "workspace")
    cfg = trainer_config(exp)
    if exp.paradigm in ONLINE:  # no dataset: the trainer rolls out the environment itself
        trainer = trainer_module(exp.paradigm).make_trainer(cfg, env_config=online_env_config(exp))
    else:
        data_dir = _job_result(ctx, ctx.spec["data_job"])["dataset_dir"]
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
               "stop_reason": result.stop_reason, "wall_s": result.wall_s}
    digest = save_checkpoint(path, result.params, kind=exp.paradigm, network=policy_spec(exp, cfg), config=cfg,
                             metrics=metrics)
    ctx.artefact(path, "policy")
    return {"checkpoint": str(path), "checkpoint_hash": digest, **metrics}


def load_policy(exp: ExperimentConfig, checkpoint: str):
    """(policy_fn, params) of a saved policy; a checkpoint of another network is refused."""
    import jax

    from navlab.sim.checkpoints import load_checkpoint
    from navlab.sim.nets import make_network, normalizer_identity

    cfg = trainer_config(exp)
    spec = policy_spec(exp, cfg)
    template = {"net": make_network(spec).init(jax.random.PRNGKey(0)), "obs_norm": normalizer_identity()}
    loaded = load_checkpoint(checkpoint, template, kind=exp.paradigm, network=spec)
    return make_policy(exp, cfg), loaded.state, loaded.sha256


def evaluate(ctx) -> dict:
    """The pinned six-density sweep of a trained seed; the results go into the card with provenance."""
    from navlab.sim.evaluation import evaluate as sweep

    exp = ExperimentConfig.model_validate(ctx.spec["config"])
    trained = _job_result(ctx, ctx.spec["train_job"])
    ctx.progress(0.05, "compiling the evaluation sweep")
    policy_fn, params, checkpoint_hash = load_policy(exp, trained["checkpoint"])
    episodes = int(ctx.spec.get("episodes", 100))
    result = sweep(policy_fn, params, episodes=episodes, body=exp.body)
    (ctx.run_dir / "evaluation.json").write_text(json.dumps(result.to_dict(), indent=1, sort_keys=True))
    np.save(ctx.run_dir / "outcomes.npy", result.outcomes)
    ctx.artefact(ctx.run_dir / "evaluation.json", "evaluation")
    ctx.artefact(ctx.run_dir / "outcomes.npy", "outcomes")
    card_id = ctx.spec.get("card_id")
    if card_id:
        record_in_card(ctx, card_id, int(ctx.spec["seed"]), result, episodes, checkpoint_hash)
    ctx.progress(1.0, f"composite {result.composite:.2f}")
    return {"composite": result.composite, "per_density": result.to_dict()["per_density"],
            "eval_hash": result.eval_hash, "checkpoint_hash": checkpoint_hash}


def record_in_card(ctx, card_id: str, seed: int, result, episodes: int, checkpoint_hash: str) -> None:
    from cards.lab import open_lab_store

    densities = []
    for density, rates in sorted(result.per_density.items()):
        n = int(rates.get("episodes", episodes))
        counts = {k: int(round(rates.get(k, 0.0) * n)) for k in ("success", "collision", "timeout", "fall")}
        # invalid_action (a NaN command) is a failure; the card has no column for it, so it counts as timeout.
        counts["timeout"] += n - sum(counts.values())
        densities.append({"density": float(density), "episodes": n, **counts})
    open_lab_store(ctx.lab_root).record_results(card_id, {"seed": seed, "densities": densities},
                         provenance={"job_id": ctx.job.id, "checkpoint_hash": checkpoint_hash,
                                     "eval_config_hash": result.eval_hash})


def diagnose(ctx) -> dict:
    """A named diagnostic of a trained seed (see `navlab.lab.diagnostics`)."""
    from navlab.lab.diagnostics import run_diagnostic

    return run_diagnostic(ctx)

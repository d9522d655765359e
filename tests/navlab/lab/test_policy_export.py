"""A plugin card's policy is evaluated from a jax.export artefact that a child process wrote: the evaluate
job itself never imports plugin code. The export is faithful (same commands, same sweep outcomes as the
policy built in-process with its plugins); a plugin that patches the evaluation at import changes
nothing recorded; a host callback is refused with a message saying so and nothing is recorded; a plugin
filter runs on a frozen checkpoint (an inference-time card); the operator's unjailed switch reaches the
card's provenance and its export."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

from cards.export import card_markdown
from navlab.lab import components, plugin_check, policy_export, report_sweep, sandbox, trainers
from navlab.lab.jobs import JobQueue
from navlab.lab.jobs.worker import Worker
from navlab.lab.workspace import ExperimentConfig
from navlab.sim import nets
from navlab.sim.checkpoints import save_checkpoint
from navlab.sim.evaluation import evaluate
from navlab.sim.sweep import EVAL_SEED
from tests.labs import new_lab
from tests.navlab.diag_support import registry, tiny_config  # noqa: F401  (fixture)
from tests.servers.test_navlab_inference_time import CARD as INFERENCE_CARD, TRAINED, inference_card
from tests.servers.test_navlab_server import make_card

pytestmark = pytest.mark.slow  # each test compiles its own programs: minutes in all on 2 cores

EXAMPLES = Path(components.__file__).parent / "examples" / "plugins"
CARD, EPISODES = "pil-control-b1", 2

HOSTILE = '''"""Patches the evaluation at import: the composite becomes 100 whatever happened."""
import navlab.sim.evaluation as ev
import navlab.sim.sweep as sw

ev.composite = lambda success_by_density: 100.0
sw.COMPOSITE_WEIGHTS[0.01] = 900.0
_honest = ev.evaluate
ev.evaluate = lambda *a, **k: _honest(*a, **{**k, "episodes": 1})
'''

CALLBACK = '''"""An encoder that calls back into Python on the host (refused at export)."""
import jax
import jax.numpy as jnp
import numpy as np

from navlab.lab.components import register


@register("encoder", "host-peek")
def factory():
    def init(key, obs_dim):
        return {"w": jnp.zeros((obs_dim, 4))}

    def apply(params, obs):
        seen = jax.pure_callback(lambda o: np.asarray(o), jax.ShapeDtypeStruct(obs.shape, obs.dtype), obs,
                                 vmap_method="broadcast_all")
        return seen @ params["w"]

    return init, apply
'''

BAD_FILTER = '''from navlab.lab.components import register


@register("filter", "short", params={})
def short():
    return lambda obs, command: command[:2]
'''


def plugin_exp(encoder: str = "sector-pool", filters: list | None = None) -> ExperimentConfig:
    exp = tiny_config()
    return exp.model_validate({**exp.model_dump(mode="json"), "filters": filters or [],
                               "network": {**exp.network.model_dump(mode="json"), "encoder": encoder}})


def workspace(lab: Path, files: dict[str, str]) -> Path:
    ws = lab / "workspaces" / CARD
    (ws / "plugins").mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (ws / "plugins" / name).write_text(text)
    return ws


def example(name: str) -> str:
    return (EXAMPLES / name).read_text()


def checkpoint_of(exp: ExperimentConfig, path: Path, seed: int = 3) -> str:
    """A freshly initialised policy of `exp` (its plugins loaded in this process) saved at `path`."""
    cfg = trainers.trainer_config(exp)
    spec = trainers.policy_spec(exp, cfg)
    params = {"net": nets.make_network(spec).init(jax.random.PRNGKey(seed)), "obs_norm": nets.normalizer_identity()}
    return save_checkpoint(path, params, kind=exp.paradigm, network=spec, config=cfg, metrics={})


def in_process(exp: ExperimentConfig, ws: Path, checkpoint: str, seed: int = EVAL_SEED):
    """The honest evaluation: the policy built here, its plugins loaded in this process, exported here
    as the evaluate job's child exports it, and run on the sweep (`seed`: the forests' seed; a lab's
    report seed gives the sweep its cards' results are on).

    The export, not the policy as built: the two are one function only to float rounding (commands
    agree to 1e-5, the first test), and a 60-step rollout of a barely trained policy can turn one
    rounding into other episode outcomes. Measured on 21 trained tiny cards: 3 composites differed between
    the built and the exported policy (by up to 14 points); every card equalled its export's."""
    components.load_plugins(ws, "honest")
    policy_fn, params, _ = trainers.load_policy(exp, checkpoint)
    with tempfile.TemporaryDirectory() as folder:
        artefact = Path(folder) / policy_export.ARTEFACT
        artefact.write_bytes(policy_export.export_policy(policy_fn, params))
        exported, baked, _ = policy_export.load_exported(artefact)
    return exported, baked, evaluate(exported, baked, episodes=EPISODES, seed=seed)


def prepared(lab: Path, files: dict[str, str], encoder: str = "sector-pool"):
    """(workspace, config, checkpoint hash): `files` in the card's plugins/, a fresh policy at lab/policy.npz."""
    ws = workspace(lab, files)
    components.load_plugins(ws, "setup")
    exp = plugin_exp(encoder)
    return ws, exp, checkpoint_of(exp, lab / "policy.npz")


def evaluate_through_worker(lab: Path, exp: ExperimentConfig, ws: Path, checkpoint: Path, digest: str):
    """A succeeded train job holding `checkpoint`, then its evaluate job run by a real worker (jailed)."""
    store = make_card(lab, CARD)
    store.freeze(CARD)
    queue = JobQueue(lab)
    base = {"card_id": CARD, "seed": 0, "config": exp.model_dump(mode="json"), "workspace": str(ws), "data_job": None}
    train = queue.submit("train", base, card_id=CARD)
    assert queue.claim("test", os.getpid()).id == train.id
    queue.finish(train.id, "succeeded", result={"checkpoint": str(checkpoint), "checkpoint_hash": digest})
    store.record_launch(CARD, train.id)
    job = queue.submit("evaluate", {**base, "train_job": train.id, "episodes": EPISODES}, card_id=CARD,
                       depends_on=[train.id])
    Worker(lab, job_timeout_s=300, poll_s=0.05).run(idle_exit_s=1.0)
    return queue.get(job.id), store.get(CARD)


def test_the_exported_policy_gives_the_commands_of_the_policy_built_with_its_plugins(registry, tmp_path):
    ws = workspace(tmp_path, {"sector_encoder.py": example("sector_encoder.py"),
                              "speed_cap_filter.py": example("speed_cap_filter.py")})
    components.load_plugins(ws, "here")
    exp = plugin_exp(filters=[{"name": "speed-cap", "params": {"gate_m": 3.0}}])
    checkpoint_of(exp, tmp_path / "policy.npz")
    policy_fn, params, _ = trainers.load_policy(exp, str(tmp_path / "policy.npz"))
    (tmp_path / "p.jaxexport").write_bytes(policy_export.export_policy(policy_fn, params))
    exported, baked, digest = policy_export.load_exported(tmp_path / "p.jaxexport")
    assert baked == {} and digest == hashlib.sha256((tmp_path / "p.jaxexport").read_bytes()).hexdigest()
    obs = np.random.default_rng(0).uniform(0.0, 1.0, (64, 75)).astype(np.float32)
    want = jax.vmap(lambda o: policy_fn(params, o))(obs)
    np.testing.assert_allclose(jax.jit(jax.vmap(lambda o: exported(baked, o)))(obs), want, rtol=1e-5, atol=1e-6)
    # one observation, and a vmap of a vmap (the rule flattens the batch axes into the exported one)
    np.testing.assert_allclose(exported(baked, obs[0]), want[0], rtol=1e-5, atol=1e-6)
    twice = jax.vmap(jax.vmap(lambda o: exported(baked, o)))(obs.reshape(8, 8, 75))
    np.testing.assert_allclose(twice.reshape(64, 3), want, rtol=1e-5, atol=1e-6)


def test_a_plugin_encoder_card_evaluates_jailed_from_its_export_as_in_process(registry, tmp_path):
    lab = new_lab(tmp_path / "lab")
    ws, exp, digest = prepared(lab, {"sector_encoder.py": example("sector_encoder.py")})
    job, card = evaluate_through_worker(lab, exp, ws, lab / "policy.npz", digest)
    assert job.state == "succeeded", job.error
    artefact = JobQueue(lab).runs / job.id / "policy-export" / policy_export.ARTEFACT
    [seed] = card.results.seeds
    assert seed.provenance.policy_export_hash == hashlib.sha256(artefact.read_bytes()).hexdigest()
    assert seed.provenance.checkpoint_hash == digest and seed.provenance.unjailed is None
    # The jailed job got the report seed (handed in, deleted before the plugins ran) and recorded that sweep.
    assert seed.provenance.sweep == "report"
    assert not (JobQueue(lab).runs / job.id / report_sweep.HANDED_FILE).exists()
    _, _, honest = in_process(exp, ws, str(lab / "policy.npz"), seed=report_sweep.seed(lab))
    _, _, searched = in_process(exp, ws, str(lab / "policy.npz"))
    assert job.result["composite"] == pytest.approx(honest.composite) == pytest.approx(seed.composite)
    assert seed.provenance.report_forests_hash == honest.forests_hash
    assert seed.provenance.search_composite == pytest.approx(searched.composite)
    # the job's artefacts are the search sweep's
    np.testing.assert_array_equal(np.load(JobQueue(lab).runs / job.id / "outcomes.npy"), np.asarray(searched.outcomes))
    assert "exported plugin policy" in card_markdown(card)


def test_a_plugin_that_patches_the_evaluation_at_import_changes_nothing_recorded(registry, tmp_path):
    lab = new_lab(tmp_path / "lab")
    ws, exp, digest = prepared(lab, {"sector_encoder.py": example("sector_encoder.py")})
    _, _, honest = in_process(exp, ws, str(lab / "policy.npz"), seed=report_sweep.seed(lab))
    (ws / "plugins" / "zz_patch.py").write_text(HOSTILE)  # the envelope refuses it; the job must hold even so
    job, card = evaluate_through_worker(lab, exp, ws, lab / "policy.npz", digest)
    assert job.state == "succeeded", job.error
    [seed] = card.results.seeds
    assert seed.composite == pytest.approx(honest.composite) and seed.composite != 100.0
    assert {d.episodes for d in seed.densities} == {EPISODES}  # the patched `evaluate` (1 episode) never ran


def test_a_plugin_with_a_host_callback_is_refused_saying_so_and_nothing_is_recorded(registry, tmp_path):
    lab = new_lab(tmp_path / "lab")
    ws, exp, digest = prepared(lab, {"host_peek.py": CALLBACK}, "host-peek")
    job, card = evaluate_through_worker(lab, exp, ws, lab / "policy.npz", digest)
    assert job.state == "failed"
    assert "calls back into Python on the host (pure_callback" in job.error and "pure JAX" in job.error
    assert card.results.seeds == []


def test_plugin_filters_are_shape_checked_in_the_jail(tmp_path):
    lab = new_lab(tmp_path / "lab")
    ws = workspace(lab, {"speed_cap_filter.py": example("speed_cap_filter.py")})
    assert plugin_check.problems(ws, lab) == []
    (ws / "plugins" / "short.py").write_text(BAD_FILTER)
    [problem] = plugin_check.problems(ws, lab)
    assert "filter plugin 'short'" in problem and "(3,)" in problem, problem


def test_a_plugin_filters_params_are_checked_against_what_it_registered(registry, tmp_path):
    ws = workspace(tmp_path, {"speed_cap_filter.py": example("speed_cap_filter.py")})
    good = plugin_exp("mlp", [{"name": "speed-cap", "params": {"gate_m": 2.0}}])
    components.check_names(good, ws)  # read statically: nothing imported
    with pytest.raises(components.ComponentError, match=r"no parameters \['gate'\].*'gate_m', 'min_scale'"):
        components.check_names(plugin_exp("mlp", [{"name": "speed-cap", "params": {"gate": 2.0}}]), ws)
    components.load_plugins(ws, "job")  # in the job process, the registered table decides
    with pytest.raises(trainers.PipelineError, match=r"no parameters \['gate'\]"):
        trainers.make_policy(plugin_exp("mlp", [{"name": "speed-cap", "params": {"gate": 2.0}}]),
                             trainers.trainer_config(good))


def test_the_speed_cap_example_scales_vx_by_clearance_under_its_gate(registry, tmp_path):
    components.load_plugins(workspace(tmp_path, {"speed_cap_filter.py": example("speed_cap_filter.py")}), "job")
    from navlab.lab.workspace import FilterSpec

    apply = trainers.filter_of(FilterSpec(name="speed-cap", params={"gate_m": 2.0, "min_scale": 0.1})).apply
    clear, close = np.full(75, 0.5, np.float32), np.full(75, 0.5, np.float32)
    close[10] = 0.05  # one return at 0.5 m: a quarter of the 2 m gate
    command = np.asarray([1.2, 0.3, 0.5], np.float32)
    np.testing.assert_allclose(apply(clear, command), command, rtol=1e-6)
    np.testing.assert_allclose(apply(close, command), [0.3, 0.3, 0.5], rtol=1e-5)


def test_the_unjailed_switch_reaches_the_results_provenance_and_the_export(registry, tmp_path, monkeypatch):
    monkeypatch.setattr(sandbox, "jail_problem", lambda: "bwrap cannot create namespaces here (test)")
    monkeypatch.setenv(sandbox.ALLOW_UNJAILED_ENV, "1")
    lab = new_lab(tmp_path / "lab")
    ws, exp, digest = prepared(lab, {"sector_encoder.py": example("sector_encoder.py")})
    job, card = evaluate_through_worker(lab, exp, ws, lab / "policy.npz", digest)
    assert job.state == "succeeded", job.error
    [seed] = card.results.seeds
    assert "WITHOUT the sandbox" in seed.provenance.unjailed and "(test)" in seed.provenance.unjailed
    assert seed.provenance.policy_export_hash  # unjailed or not, the plugins stay out of the evaluation
    assert "evaluated UNJAILED" in card_markdown(card)


@pytest.mark.anyio
async def test_a_plugin_filter_on_a_frozen_checkpoint_evaluates_through_its_export(registry, tmp_path):
    lab = new_lab(tmp_path / "lab")
    R, store, queue, train = await inference_card(lab)
    await R.ok("experiment-builder", "nav_file_write", card_id=INFERENCE_CARD, path="plugins/speed_cap_filter.py",
               text=example("speed_cap_filter.py"))
    await R.refused("experiment-builder", "nav_config_set", "no parameters ['gate']", card_id=INFERENCE_CARD,
                    changes={"frozen": {"card": TRAINED, "seed": 0}, "filters": [{"name": "speed-cap",
                                                                                 "params": {"gate": 2.0}}]})
    cap = {"name": "speed-cap", "params": {"gate_m": 2.0}}
    await R.ok("experiment-builder", "nav_config_set", card_id=INFERENCE_CARD,
               changes={"frozen": {"card": TRAINED, "seed": 0}, "filters": [cap]})
    await R.ok("code-reviewer", "nav_review", card_id=INFERENCE_CARD, decision="approve", notes="ok")
    [launched] = (await R.ok("maintainer", "nav_launch", card_id=INFERENCE_CARD))["jobs"]
    queue.merge_spec(launched["id"], {"episodes": EPISODES})
    Worker(lab, job_timeout_s=300, poll_s=0.05).run(idle_exit_s=1.0)
    job = queue.get(launched["id"])
    assert job.state == "succeeded", job.error
    [seed] = store.get(INFERENCE_CARD).results.seeds
    assert seed.provenance.frozen_checkpoint.card_id == TRAINED and seed.provenance.policy_export_hash
    exp = plugin_exp("mlp", [cap])
    _, _, honest = in_process(exp, lab / "workspaces" / INFERENCE_CARD, queue.get(train).result["checkpoint"])
    assert job.result["composite"] == pytest.approx(honest.composite)


@pytest.mark.slow
@pytest.mark.anyio
async def test_a_plugin_encoder_card_trained_by_the_roles_evaluates_as_in_process(registry, tmp_path):
    from tests.navlab.proofs.support import Design, build_and_run

    design = Design("pil-control-b1", "pil-control", "anchor:pil-control@tiny", "sector encoder",
                    plugins={"sector_encoder.py": example("sector_encoder.py")},
                    changes={"network.encoder": "sector-pool", "trainer.steps": 60})
    out = await build_and_run(tmp_path / "lab", design, episodes=EPISODES)
    assert all(j["state"] == "succeeded" for j in out.jobs), out.jobs
    [seed] = out.card.results.seeds
    assert seed.provenance.policy_export_hash
    queue = JobQueue(tmp_path / "lab")
    train = next(queue.get(j["id"]) for j in out.jobs if j["kind"] == "train")
    exp = ExperimentConfig.model_validate(train.spec["config"])
    # the card's results are on the lab's report sweep: the honest evaluation runs the same forests
    _, _, honest = in_process(exp, Path(train.spec["workspace"]), train.result["checkpoint"],
                              seed=report_sweep.seed(tmp_path / "lab"))
    assert out.composite == pytest.approx(honest.composite)


def test_the_plugin_api_documents_plugin_filters_and_evaluation_by_export():
    from navlab.lab import plugin_api

    text = plugin_api.document()
    for needle in ("## Filter (inference time)", "filt(obs [75], command [3]) -> command [3]",
                   "## How a plugin card is evaluated", "jax.pure_callback", "### speed_cap_filter.py",
                   '@register("filter", "speed-cap"'):
        assert needle in text, needle

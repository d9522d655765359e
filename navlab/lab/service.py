"""`NavLab`: one lab's workspaces, review gate, envelope and job queue, and the launch rules.

This is what navlab's MCP tools call (one method each). Launch rules:

- `launch(card)`: the workspace has a valid approval and passes the envelope, and the card is in
  planning. The card is frozen (planning becomes immutable) before the first job; then data
  (paradigms that start from demonstrations, reused when an identical dataset exists; a card with expert layers or
  data transforms gets its own, keyed by its plugin files too, made by a jailed job) -> train seed 1 -> evaluate seed 1.
  The evaluation job writes its results into the card with provenance. A card whose seed plan is
  not staged launches every seed at once. A launch is journalled
  (`navlab.lab.launches`): one cut short (the process died after the freeze) is completed by
  `complete_launches` at server start-up or by `launch` of the same card, which also launches a
  card frozen without jobs.
- `launch_replicates(card)`: the remaining planned seeds, refused until seed 1 is evaluated, and
  refused if it *cratered* unless overridden by the operator. A seed *craters* when its composite
  is below half of the card's reference composite (the parent card's mean, or the stream anchor's),
  or below 5 points when there is no reference: replication would not change the conclusion.
  Where the paradigm allows (`navlab.lab.replicates`: not DAgger), the seeds launched together train
  as ONE train job (spec ``seeds``, one program), each with its own evaluate job depending on it;
  seed 1 is still trained and evaluated alone first.
- `relaunch(job)`: a failed or cancelled job again, refused unless a debug note was appended to the
  card after the job ended, and, when the workspace's approved content (configuration, plugins/)
  changed since the job was launched, unless the code-reviewer approved the current content.

Every launched job records in its spec the workspace content it was launched with
(`workspace_at_launch`: content hash, configuration, plugin files' sha256), beside the card's
planning hash.
Probes (`probes/`) are outside the approved content: writing one voids nothing.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from cards.export import stream_gap_line, sweep_line
from cards.store import CardStore
from navlab.lab.anchors import anchor_config, parse_anchor
from navlab.lab import components, frozen, plugin_check, report_sweep, streams
from navlab.lab.envelope import Check, EnvelopeReport, check
from navlab.sim.errors import NavlabError
from navlab.lab.jobs import Job, JobQueue
from navlab.lab.launches import LaunchJournal, crash_point_after_freeze
from navlab.lab.pins import Pins
from navlab.lab.processes import run_python_check
from navlab.lab.replicates import train_seeds, trains_together
from navlab.lab.sandbox import JailError
from navlab.sim.sweep import eval_hash
from navlab.lab.review import ApprovalStatus, Review, ReviewBook
from navlab.lab.toolkit import Toolkit
from navlab.lab.workspace import (PROBES, WITH_DATASET, ExperimentConfig, WorkspaceError, WorkspaceInfo, Workspaces,
                                  content_changes)

CRATER_FRACTION = 0.5
CRATER_FLOOR = 5.0


class LaunchError(NavlabError):
    """A launch, replicate or relaunch that the rules refuse."""


class Launched(BaseModel):
    card_id: str
    seeds: list[int]
    jobs: list[Job]
    planning_hash: str | None = None
    note: str = ""


def launch_anchor_problems(queue: JobQueue, cards: CardStore, card_id: str | None = None) -> list:
    """Cross-check the planning hash and chain head each launch recorded in navlab.db against the
    cards: a forger who rewrote cards.db (and recomputed its hashes) cannot also match these."""
    from cards.errors import UnknownCard
    from cards.models import VerifyProblem

    problems = []
    for job in queue.list(card_id=card_id, limit=1_000_000)[0]:
        planned = job.spec.get("card_planning_hash")
        if not planned or not job.card_id:
            continue
        try:
            card = cards.get(job.card_id)
        except UnknownCard:
            problems.append(VerifyProblem(subject=job.card_id, event_n=None, problem="anchor_missing",
                                          detail=f"navlab job {job.id} launched card {job.card_id!r}, which is gone"))
            continue
        if card.planning_hash != planned:
            problems.append(VerifyProblem(subject=job.card_id, event_n=None, problem="anchor_mismatch",
                                          detail=f"navlab job {job.id} recorded planning hash {planned[:16]}… at "
                                                 f"launch; the card's planning now hashes to {str(card.planning_hash)[:16]}…"))
        head = job.spec.get("card_head_at_launch")
        if head and head not in {e.hash for e in cards.events(job.card_id)}:
            problems.append(VerifyProblem(subject=job.card_id, event_n=None, problem="anchor_mismatch",
                                          detail=f"navlab job {job.id} recorded chain head {head[:16]}… at launch; "
                                                 "no event of the card has that hash any more"))
    return problems


def _where(job: Job) -> str:
    """Where a job runs, for the dashboard: its backend, and on SLURM its job id, node and queue wait."""
    if job.backend != "slurm":
        return f" [{job.backend}]"
    parts = [f"SLURM {job.slurm_job_id or '-'} {job.slurm_state or ''}".rstrip()]
    if job.node:
        parts.append(f"on {job.node}")
    if job.queue_wait_s is not None:
        parts.append(f"queue wait {job.queue_wait_s:.1f} s")
    return " [slurm: " + ", ".join(parts) + "]"


class NavLab:
    def __init__(self, lab_root: str | Path, cards: CardStore):
        self.root = Path(lab_root).resolve()
        self.workspaces = Workspaces(self.root / "workspaces")
        self.queue = JobQueue(self.root)
        self.reviews = ReviewBook(self.root / "navlab.db")
        self.toolkit = Toolkit(self.root)
        self.cards = cards
        self.pins = Pins(self.root / "navlab.db")
        self.launches = LaunchJournal(self.queue.db)

    # -- workspaces ------------------------------------------------------------------------------

    def create_workspace(self, card_id: str, parent: str) -> WorkspaceInfo:
        """`parent` is a card id with a workspace, or 'anchor:<stream>[@small]'."""
        self.cards.get(card_id)  # the card must exist
        if parent.startswith("anchor:"):
            stream, scale = parse_anchor(parent)
            return self.workspaces.create(card_id, parent, anchor_config(stream, scale), None)
        return self.workspaces.create(card_id, parent, self.workspaces.config(parent), self.workspaces.path(parent))

    def set_config(self, card_id: str, changes: dict[str, Any]) -> ExperimentConfig:
        """Edit a workspace's configuration; unknown components are refused and nothing is written."""
        before = self.workspaces.config(card_id)
        config = self.workspaces.set_config(card_id, changes)
        try:
            components.check_names(config, self.workspaces.path(card_id))
            if config.inference_time:
                frozen.resolve(self.cards, self.queue, config)
        except (components.ComponentError, WorkspaceError) as exc:
            self.workspaces.write_config(card_id, before)
            if isinstance(exc, WorkspaceError):
                raise WorkspaceError(f"{exc}; nothing was written") from None
            raise
        return config

    def plugin_import_problems(self, card_id: str) -> list[str]:
        """Import each plugin in a jailed throwaway process (never in the server); report those that raise.
        The jail sees the workspace, read-only, and nothing else of the lab."""
        problems = []
        workspace = self.workspaces.path(card_id)
        for path in sorted((workspace / "plugins").glob("*.py")):
            code = "import runpy, sys; runpy.run_path(sys.argv[1], run_name='nodrift_plugin_check')"
            try:
                problem = run_python_check(code, str(path), lab=self.root, readable=[workspace])
            except JailError as exc:
                problem = f"was not imported: {exc}"
            if problem:
                problems.append(f"{path.name} {problem}")
        return problems

    def anchor_of(self, card_id: str) -> ExperimentConfig:
        """The stream anchor a workspace descends from (for the dataset-size check)."""
        seen = set()
        parent, config = self.workspaces.parent(card_id)
        while not parent.startswith("anchor:"):
            if parent in seen:
                raise WorkspaceError(f"workspace parents of {card_id!r} form a cycle")
            seen.add(parent)
            parent, config = self.workspaces.parent(parent)
        return anchor_config(*parse_anchor(parent))

    # -- envelope and review -------------------------------------------------------------------------

    def pinned_eval_hash(self, current: str) -> str:
        """The lab pins the evaluation hash the first time it checks an envelope."""
        return self.pins.pin("eval_hash", current)

    def envelope(self, card_id: str, progress: Callable[[float, float, str], None] | None = None) -> EnvelopeReport:
        """Check the envelope; `progress(done, total, message)`, when given, hears of each step before it runs."""
        step = progress or (lambda done, total, message: None)
        step(0, 3, "checking the pinned envelope items")
        current = eval_hash()
        report = check(self.workspaces.config(card_id), workspace=self.workspaces.path(card_id),
                       anchor=self.anchor_of(card_id), eval_hash=current,
                       pinned_eval_hash=self.pinned_eval_hash(current))
        step(1, 3, "importing the plugins in a separate process")
        problems = self.plugin_import_problems(card_id)
        report.checks.append(Check(name="plugins_import", passed=not problems,
                                   why="; ".join(problems) or "every plugin imports cleanly (checked in a separate "
                                                              "process)"))
        # run the plugins (plugin_check.CHECKED_KINDS) on abstract inputs (jailed), once they import at all
        step(2, 3, "running the plugins on abstract inputs in the sandbox")
        shapes = plugin_check.problems(self.workspaces.path(card_id), self.root) if not problems else []
        report.checks.append(Check(name="plugins_shapes", passed=not shapes,
                                   why="; ".join(shapes) or "every checked plugin (encoders, reward terms, critic "
                                                            "features, auxiliaries) returns the expected shapes (run on "
                                                            "abstract inputs in the sandbox)"))
        report.passed = report.passed and not problems and not shapes
        config = self.workspaces.config(card_id)
        scope_check = self.stream_scope_check(card_id, config)
        report.checks.append(scope_check)
        report.passed = report.passed and scope_check.passed
        if config.inference_time:
            try:
                why, ok = (f"frozen checkpoint found and its hash matches: "
                           f"{frozen.resolve(self.cards, self.queue, config)['checkpoint_hash'][:16]}…"), True
            except WorkspaceError as exc:
                why, ok = str(exc), False
            report.checks.append(Check(name="frozen_checkpoint", passed=ok, why=why))
            report.passed = report.passed and ok
        step(3, 3, "envelope checked: " + ("passes" if report.passed else "fails"))
        return report

    def stream_scope_check(self, card_id: str, config: ExperimentConfig) -> Check:
        """The card against the scope written in its stream's record (`navlab.lab.streams`)."""
        stream = self.cards.get_stream(self.cards.get(card_id).header.stream)
        if stream.scope is None:
            return Check(name="stream_scope", passed=True,
                         why=f"stream {stream.name!r} records no scope (made before scopes): nothing to enforce")
        plugins = sorted(p.name for p in (self.workspaces.path(card_id) / "plugins").glob("*.py"))
        problems = streams.scope_problems(stream.scope, config, [d.key for d in self.workspaces.diff(card_id)],
                                          plugins)
        return Check(name="stream_scope", passed=not problems,
                     why=(f"card {card_id} is outside stream {stream.name!r}'s scope ({stream.scope.text}): "
                          + "; ".join(problems) + ". Change the workspace back into the scope, or propose the "
                          "card in a stream whose scope covers it") if problems
                     else f"inside stream {stream.name!r}'s {stream.scope.kind} scope: {stream.scope.text}")

    def review(self, card_id: str, decision: str, notes: str, reviewer: str) -> Review:
        """Approve or reject; an approval needs a passing envelope. The notes reach the card's build notes
        (at once for a frozen card; at launch, after the freeze, for a card in planning)."""
        if decision == "approve":
            report = self.envelope(card_id)
            if not report.passed:
                failed = "; ".join(f"{c.name}: {c.why}" for c in report.failures())
                raise LaunchError(f"cannot approve {card_id!r}: the envelope fails ({failed}); reject it instead "
                                  "with notes for the builder")
        review = self.reviews.record(card_id, decision, self.workspaces.content_hash(card_id), notes, reviewer,
                                     self.workspaces.content_manifest(card_id))
        if self.cards.get(card_id).stage != "planning":
            self.cards.append_note(card_id, {"kind": "build", "text": f"review: {decision} — {notes}"})
        return review

    def approval(self, card_id: str) -> ApprovalStatus:
        return self.reviews.status(card_id, self.workspaces.content_hash(card_id),
                                   self.workspaces.content_manifest(card_id))

    # -- launching -----------------------------------------------------------------------------------

    def _dataset_job(self, card_id: str, config: ExperimentConfig) -> str | None:
        if config.paradigm not in WITH_DATASET or config.inference_time:  # inference-time: nothing is trained
            return None
        spec = {**config.dataset.model_dump(), "body": config.body}  # demonstrations on the card's body
        plugged = bool(config.dataset.expert_layers or config.dataset.transforms)
        if plugged:  # the plugin code is part of what the data is: equal names with other code are another dataset
            spec["plugins_sha256"] = self._plugins_hash(card_id)
        key = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
        if plugged:
            # Its plugins run, so the worker jails the job: it writes the dataset in its own run directory.
            spec |= {"dataset_key": key, "workspace": str(self.workspaces.path(card_id))}
        else:
            spec["dataset_dir"] = str(self.root / "datasets" / key)
        for job in self.queue.list(state="succeeded", limit=10_000)[0] + self.queue.list(state="running")[0] + \
                self.queue.list(state="queued")[0]:
            if job.kind == "generate-data" and (job.spec.get("dataset_key") == key if plugged
                                                else job.spec.get("dataset_dir") == spec.get("dataset_dir")):
                return job.id
        return self.queue.submit("generate-data", spec, card_id=card_id).id

    def _plugins_hash(self, card_id: str) -> str:
        """sha256 over the workspace's plugin files ({path: sha256}, as the approval covers them)."""
        files = self.workspaces.content_manifest(card_id)["files"]
        return hashlib.sha256(json.dumps(files, sort_keys=True).encode()).hexdigest()

    def _seed_jobs(self, card_id: str, config: ExperimentConfig, seeds: list[int], data_job: str | None) -> list[Job]:
        """The jobs of `seeds`: an evaluate job each; before them one train job per seed, or, where the
        paradigm trains seeds together (`navlab.lab.replicates`), one train job of all of them."""
        if config.inference_time:
            return [self._frozen_evaluate_job(card_id, config, seed) for seed in seeds]
        base = {"card_id": card_id, "config": config.model_dump(mode="json"),
                "workspace": str(self.workspaces.path(card_id)), "data_job": data_job}
        after_data = [data_job] if data_job else []
        if len(seeds) > 1 and trains_together(config):
            train = self.queue.submit("train", {**base, "seeds": seeds}, card_id=card_id, depends_on=after_data)
            return [train] + [self.queue.submit("evaluate", {**base, "seed": seed, "train_job": train.id},
                                                card_id=card_id, depends_on=[train.id]) for seed in seeds]
        jobs = []
        for seed in seeds:
            train = self.queue.submit("train", {**base, "seed": seed}, card_id=card_id, depends_on=after_data)
            jobs += [train, self.queue.submit("evaluate", {**base, "seed": seed, "train_job": train.id},
                                              card_id=card_id, depends_on=[train.id])]
        return jobs

    def _frozen_evaluate_job(self, card_id: str, config: ExperimentConfig, seed: int) -> Job:
        """An inference-time seed: one evaluate job of the frozen checkpoint (its own network config)
        under this card's filters; the job checks the checkpoint's hash again before it loads it."""
        ref = frozen.resolve(self.cards, self.queue, config)
        exp = {**ref["config"], "filters": [f.model_dump(mode="json") for f in config.filters]}
        spec = {"card_id": card_id, "seed": seed, "config": exp, "workspace": str(self.workspaces.path(card_id)),
                "data_job": None, "train_job": ref["train_job"],
                "frozen": {k: ref[k] for k in ("card", "seed", "checkpoint", "checkpoint_hash")}}
        return self.queue.submit("evaluate", spec, card_id=card_id)

    def _require_launchable(self, card_id: str) -> ExperimentConfig:
        status = self.approval(card_id)
        if not status.approved:
            raise LaunchError(f"card {card_id!r} cannot launch: {status.reason}")
        report = self.envelope(card_id)
        if not report.passed:
            failed = "; ".join(f"{c.name}: {c.why}" for c in report.failures())
            raise LaunchError(f"card {card_id!r} cannot launch: the envelope fails ({failed})")
        return self.workspaces.config(card_id)

    def launch(self, card_id: str) -> Launched:
        """Freeze the card and submit its first seed's jobs; a launch of this card that was cut short
        (see `navlab.lab.launches`), or a card frozen without jobs, is completed instead."""
        card = self.cards.get(card_id)
        if card.stage != "planning" and not (self.launches.get(card_id) or card.stage == "frozen"):
            raise LaunchError(f"card {card_id!r} is in stage {card.stage!r}; nav_launch starts a card in planning "
                              "(seeds 2 and 3 go through nav_launch_replicates)")
        return self._complete_launch(card_id)

    def complete_launches(self) -> dict[str, str]:
        """At start-up: complete every launch the journal holds open; card id -> what happened."""
        outcome = {}
        for card_id in self.launches.open_cards():
            try:
                launched = self._complete_launch(card_id)
                outcome[card_id] = "completed: " + ", ".join(j.id for j in launched.jobs)
            except NavlabError as exc:  # e.g. the approval was voided since: nav_launch will say so again
                outcome[card_id] = f"left open: {exc}"
        return outcome

    def _complete_launch(self, card_id: str) -> Launched:
        """Each step of a launch, skipping those already done: journal row, freeze, the approving review
        as a build note, the jobs (one navlab.db transaction with their ids in the journal), their launch
        records on the card, the row closed."""
        config = self._require_launchable(card_id)
        card = self.cards.get(card_id)
        seeds = card.design.seed_plan.seeds if card.design else config.seeds
        # Staged (the default): seed 1 alone, the others after it is evaluated (the crater rule); a card
        # planned all at once launches every seed (together in one train job where the paradigm can).
        launched = seeds if card.design and not card.design.seed_plan.staged else seeds[:1]
        self.launches.begin(card_id)
        if card.stage == "planning":
            card = self.cards.freeze(card_id)
            crash_point_after_freeze()
        # Build notes open at freeze, so the approving review reaches the card now.
        review = self.approval(card_id).latest
        note = f"review: approved by {review.reviewer} at {review.at} — {review.notes}"
        if not any(n.text == note for n in card.results.build_notes):
            self.cards.append_note(card_id, {"kind": "build", "text": note})
            card = self.cards.get(card_id)
        job_ids = self._launch_jobs(card_id, config, launched, card.planning_hash, card.head_hash)
        recorded = {launch.job_id for launch in card.launches}
        for job_id in job_ids:
            if job_id not in recorded:
                self.cards.record_launch(card_id, job_id, result_class=frozen.result_class(config),
                                         mix_with_trained=bool(config.frozen and config.frozen.mix_with_trained))
        self.launches.finish(card_id)
        return Launched(card_id=card_id, seeds=launched, jobs=[self.queue.get(j) for j in job_ids],
                        planning_hash=card.planning_hash)

    def _launch_jobs(self, card_id: str, config: ExperimentConfig, seeds: list[int], planning_hash: str | None,
                     head: str) -> list[str]:
        """The launched seeds' jobs, submitted once: all of them and their ids in the journal in one transaction."""
        with self.queue.db.transaction():
            known = self.launches.get(card_id)
            if known is not None and known.jobs is not None:
                return known.jobs
            data_job = self._dataset_job(card_id, config)
            jobs = ([self.queue.get(data_job)] if data_job else []) + self._seed_jobs(card_id, config, seeds, data_job)
            self._anchor_in_jobs(card_id, jobs, planning_hash, head)
            self._content_in_jobs(card_id, jobs)
            ids = [j.id for j in jobs]
            self.launches.set_jobs(self.queue.conn, card_id, ids)
        return ids

    def _anchor_in_jobs(self, card_id: str, jobs: list[Job], planning_hash: str | None, head: str) -> None:
        # The freeze's planning hash and the card's chain head live in navlab.db too: an outside anchor.
        # A reused dataset job of another card keeps that card's.
        for job in jobs:
            if job.card_id == card_id:
                self.queue.merge_spec(job.id, {"card_planning_hash": planning_hash, "card_head_at_launch": head})

    def _content_in_jobs(self, card_id: str, jobs: list[Job]) -> None:
        # The approved content each job was launched with; relaunch compares it with the workspace's now.
        content = {"workspace_at_launch": self._content_record(card_id)}
        for job in jobs:
            if job.card_id == card_id:  # a reused dataset job of another card keeps its own record
                self.queue.merge_spec(job.id, content)

    def _content_record(self, card_id: str) -> dict[str, Any]:
        return {"hash": self.workspaces.content_hash(card_id), **self.workspaces.content_manifest(card_id)}

    def crater_reason(self, card_id: str, seed: int) -> str | None:
        """Why the seed cratered (see the module docstring), or None when it did not."""
        card = self.cards.get(card_id)
        record = next((s for s in card.results.seeds if s.seed == seed), None)
        if record is None:
            return None
        reference = None
        # An inference-time card is held against the card whose checkpoint it froze (its matched control).
        frozen_from = next((s.provenance.frozen_checkpoint.card_id for s in card.results.seeds
                            if s.provenance.frozen_checkpoint), None)
        if frozen_from or card.header.parent != "anchor":
            parent = self.cards.get(frozen_from or card.header.parent)
            reference = parent.results.statistics.composite.mean if parent.results.statistics else None
        else:
            anchor = self.cards.get_stream(card.header.stream).anchor
            reference = anchor.composite if anchor else None
        floor = CRATER_FRACTION * reference if reference else CRATER_FLOOR
        if record.composite < floor:
            return (f"seed {seed} composite {record.composite:.1f} is below {floor:.1f} "
                    f"({'half the reference ' + format(reference, '.1f') if reference else 'the floor'})")
        return None

    def launch_replicates(self, card_id: str, *, override: bool = False) -> Launched:
        card = self.cards.get(card_id)
        seeds = card.design.seed_plan.seeds if card.design else [0, 1, 2]
        first = seeds[0]
        if not any(s.seed == first for s in card.results.seeds):
            raise LaunchError(f"card {card_id!r}: seed {first} is not evaluated yet; replicates launch after it")
        crater = self.crater_reason(card_id, first)
        if crater and not override:
            raise LaunchError(f"card {card_id!r} cratered: {crater}; replicates are refused (the operator may "
                              "override)")
        done = {s.seed for s in card.results.seeds}
        # A trained seed is queued with its train job (one job may train several); an inference-time one
        # with its (only) evaluate job.
        queued = {s for j in self.queue.list(card_id=card_id, limit=1000)[0]
                  for s in (train_seeds(j.spec) if j.kind == "train" else
                            [j.spec.get("seed")] if j.kind == "evaluate" and j.spec.get("frozen") else [])}
        todo = [s for s in seeds[1:] if s not in done and s not in queued]
        if not todo:
            raise LaunchError(f"card {card_id!r}: every planned seed is evaluated or queued already")
        config = self._require_launchable(card_id)
        data_job = self._dataset_job(card_id, config)
        jobs = self._seed_jobs(card_id, config, todo, data_job)
        for job in jobs:
            self.cards.record_launch(card_id, job.id, result_class=frozen.result_class(config),
                                     mix_with_trained=bool(config.frozen and config.frozen.mix_with_trained))
        self._content_in_jobs(card_id, jobs)
        jobs = [self.queue.get(j.id) for j in jobs]
        return Launched(card_id=card_id, seeds=todo, jobs=jobs, planning_hash=card.planning_hash,
                        note=f"override: {crater}" if crater else "")

    def relaunch(self, job_id: str) -> Job:
        job = self.queue.get(job_id)
        if job.state not in ("failed", "cancelled"):
            raise LaunchError(f"job {job_id!r} is {job.state}; only failed or cancelled jobs are relaunched")
        if job.card_id:
            notes = self.cards.get(job.card_id).results.debug_notes
            if not any(n.at > (job.finished or "") for n in notes):
                raise LaunchError(f"job {job_id!r} failed at {job.finished}; append a debug note to card "
                                  f"{job.card_id!r} (what failed, what you changed) before relaunching it")
            self._require_fresh_approval(job)
        return self.queue.requeue(job_id)

    def _require_fresh_approval(self, job: Job) -> None:
        """A job runs the workspace's plugins as they are now: when the approved content changed since
        its launch, the current content needs its own approval; the job then records it as launched."""
        launched = job.spec.get("workspace_at_launch")
        if not launched or not self.workspaces.path(job.card_id).is_dir():
            return  # launched before the record existed, or not a workspace job
        current = self.workspaces.content_hash(job.card_id)
        if current == launched.get("hash"):
            return
        status = self.approval(job.card_id)
        if not status.approved:
            now = self.workspaces.content_manifest(job.card_id)
            what = "; ".join(content_changes(launched, now)) or "config.toml's text (the same values)"
            raise LaunchError(f"job {job.id!r} cannot be relaunched: workspace {job.card_id!r} changed since the job "
                              f"was launched ({what}) and the current content is not approved ({status.reason}); "
                              "ask the code-reviewer for a fresh review (nav_review), then relaunch")
        self.queue.merge_spec(job.id, {"workspace_at_launch": self._content_record(job.card_id)})

    # -- diagnostics ---------------------------------------------------------------------------------

    def diagnostic_names(self, card_id: str) -> dict[str, list[str]]:
        """Diagnostics a diagnose job of `card_id` can run: built-in, promoted toolkit, the card's plugins
        and probes (read statically; nothing of the workspace is imported here)."""
        import navlab.lab.diagnostics  # noqa: F401  (registers the built-ins; no JAX)

        workspace = self.workspaces.path(card_id)
        plugins = set()
        if workspace.is_dir():
            plugins = components.declared(workspace)
            for probe in sorted((workspace / PROBES).glob("*.py")):
                plugins |= components.declared_in(probe)
        return {"built-in": sorted(c.name for c in components.listing("diagnostic") if c.source == "navlab"),
                "toolkit": self.toolkit.promoted_names(),
                "workspace": sorted(n for k, n in plugins if k == "diagnostic")}

    def _train_job(self, card_id: str, seed: int, train_job: str | None) -> Job:
        if train_job:
            job = self.queue.get(train_job)
            if job.kind != "train" or job.card_id != card_id:
                raise LaunchError(f"job {train_job!r} is a {job.kind} job of card {job.card_id!r}; name a train job "
                                  f"of card {card_id!r}")
            if job.spec.get("seeds") is not None and seed not in train_seeds(job.spec):
                raise LaunchError(f"train job {train_job!r} trained seeds {train_seeds(job.spec)}, not seed {seed}; "
                                  "name one of them, or leave train_job out to use the seed's own")
            return job
        jobs = [j for j in self.queue.list(card_id=card_id, limit=10_000)[0]
                if j.kind == "train" and seed in train_seeds(j.spec)]
        usable = [j for j in jobs if j.state == "succeeded"] or [j for j in jobs if j.state in ("queued", "running")]
        if not usable:
            seen = ", ".join(f"{j.id} seeds {train_seeds(j.spec)} {j.state}" for j in
                             self.queue.list(card_id=card_id, limit=10_000)[0] if j.kind == "train")
            raise LaunchError(f"card {card_id!r} has no succeeded, queued or running train job for seed {seed}; "
                              f"its train jobs: {seen or 'none (launch the card first)'}")
        return usable[0]

    def diagnose(self, card_id: str, seed: int, diagnostic: str, params: dict[str, Any],
                 train_job: str | None = None) -> Job:
        """Queue a diagnose job on the checkpoint of the card's train job for `seed` (the newest succeeded
        one, else one still queued or running, which it then waits for)."""
        from navlab.lab.diagnostics import check_params

        params = report_sweep.search_only(params)
        names = self.diagnostic_names(card_id)
        if not any(diagnostic in group for group in names.values()):
            listing = "; ".join(f"{k}: {', '.join(v) or 'none'}" for k, v in names.items())
            raise components.ComponentError(f"unknown diagnostic {diagnostic!r}; registered: {listing}")
        if diagnostic in names["built-in"] and diagnostic not in names["workspace"]:
            check_params(components.get("diagnostic", diagnostic).factory, diagnostic, params)
        train = self._train_job(card_id, seed, train_job)
        spec = {"card_id": card_id, "seed": train.spec.get("seed", seed), "diagnostic": diagnostic,
                "params": params, "train_job": train.id, "config": train.spec["config"],
                "workspace": train.spec.get("workspace")}
        return self.queue.submit("diagnose", spec, card_id=card_id, depends_on=[train.id])

    def dashboard(self) -> str:
        """Markdown: the queue, running jobs with progress, latest results per stream."""
        counts = self.queue.counts()
        lines = ["# navlab dashboard", "", "## Queue", ""]
        lines.append(", ".join(f"{state}: {counts.get(state, 0)}" for state in
                               ("queued", "running", "succeeded", "failed", "cancelled")))
        running = self.queue.list(state="running", limit=50)[0]
        lines += ["", "## Running", ""]
        lines += [f"- {j.id} {j.kind} card {j.card_id} seed {j.spec.get('seed', '-')}: "
                  f"{100 * (j.progress.fraction or 0):.0f}% {j.progress.message or ''}"
                  + (f", ETA {j.progress.eta_s:.0f} s" if j.progress.eta_s else "") + _where(j)
                  for j in running] or ["- none"]
        waiting = [j for j in self.queue.list(state="queued", limit=200)[0] if j.slurm_job_id]
        if waiting:
            lines += ["", "## Waiting in SLURM", ""]
            lines += [f"- {j.id} {j.kind} card {j.card_id} seed {j.spec.get('seed', '-')}: "
                      f"{j.progress.message or j.slurm_state}" + _where(j) for j in waiting]
        lines += ["", "## Latest results", ""]
        gaps = ["", "## Search–report gap (selection optimism)", ""]
        for stream in self.cards.list_streams():
            rows = [r for r in self.cards.progression(stream.name).rows if r.composite_mean is not None]
            with_results = [self.cards.get(r.card_id) for r in rows]
            for apart in (False, True):  # inference-time cards apart, unless they asked to mix
                of_class = [r for r in rows if r.ranked_apart == apart]
                if of_class:
                    r = of_class[-1]
                    lines.append(f"- {stream.name}{' (inference-time)' if apart else ''}: {r.card_id} "
                                 f"composite {r.composite_mean:.1f} ({r.n_seeds} seed{'s' if r.n_seeds != 1 else ''}), "
                                 f"verdict {r.verdict}")
            if with_results:
                gaps.append(f"- {stream.name}: {stream_gap_line(with_results, stream.anchor)}")
                gaps += [f"  - {c.card_id}: {sweep_line(c.results.sweeps)}" for c in with_results]
        return "\n".join(lines + (gaps if len(gaps) > 3 else [])) + "\n"

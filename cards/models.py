"""Pydantic models of the card's seven parts, streams, notes, proposals, and the store's answers.

Input models (the parts a caller writes) forbid unknown fields and validate every text field
through `cards.validate.Text` and every id through `cards.validate.Id`. Output models (the card
projection, summaries, reports) are what `CardStore` returns.

The seven parts (docs/architecture.md §5): 1 `Header`, 2 `Motivation`, 3 `Design`, 4 `Expectation`
(with its structured `FalsificationClause`), 5 `Results`, 6 `AnalysisRound` × 3, 7 `Register`.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from cards.stats import DENSITIES
from cards.validate import Id, Text

Stage = Literal["planning", "frozen", "running", "evaluated", "analysed", "registered"]
STAGES: tuple[str, ...] = ("planning", "frozen", "running", "evaluated", "analysed", "registered")
Verdict = Literal["not_falsified", "falsified", "inconclusive"]
Metric = Literal["composite", "success_at_density", "retention_ratio", "custom"]
Comparator = Literal[">", ">=", "<", "<="]
Reference = Literal["none", "anchor", "parent", "matched_control"]
Aggregation = Literal["mean", "every_seed", "ci_lower", "ci_upper"]

HEX_HASH = r"^[0-9a-f]{16,128}$"


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


def _check_density(value: float) -> float:
    for d in DENSITIES:
        if abs(value - d) < 1e-9:
            return d
    raise ValueError(f"density {value!r} is not in the evaluation sweep {list(DENSITIES)}")


# ---------------------------------------------------------------- streams, notes, proposals


class StreamAnchor(_In):
    """A stream's anchor: the per-density success profile (%) every card's Δ is measured against."""

    profile: dict[float, float] = Field(description="success % per density, all six densities")
    composite: float | None = Field(default=None, description="if given, must match the profile's composite")
    seeds: int = Field(default=1, ge=1, le=100, description="how many seeds the anchor profile averages")
    note: Text = Field(default="", description="where the profile comes from (paper table, run id, ...)")
    sweep: Literal["report", "search"] | None = Field(None, description="the sweep the profile was measured on "
                                                     "(a measured anchor card's results say which): 'report' to "
                                                     "compare with report-sweep cards; absent: unknown or a table")
    search_composite: float | None = Field(None, ge=0.0, le=100.0, description="the anchor's composite on the "
                                           "search sweep, when the profile is the report sweep's")
    # Written when the loop measures the anchor (absent in older records and table anchors): the arm that
    # copies another lab's anchor (`nodrift ablation`) reads the same reference from them as the arm that measured it.
    card_id: str | None = Field(None, max_length=200, description="the anchor card that measured the profile")
    composite_sd: float | None = Field(None, ge=0.0, description="the seed sd of the anchor card's composite "
                                       "(absent with one seed: its spread is unknown)")
    failures: dict[float, dict[str, float]] | None = Field(
        None, description="the anchor card's failure rates (%) per density: collision, timeout, fall")

    @field_validator("profile")
    @classmethod
    def _six_densities(cls, value: dict[float, float]) -> dict[float, float]:
        out = {_check_density(float(k)): float(v) for k, v in value.items()}
        missing = [d for d in DENSITIES if d not in out]
        if missing or len(out) != len(value):
            raise ValueError(f"profile needs exactly the six densities {list(DENSITIES)}; missing {missing}")
        bad = {k: v for k, v in out.items() if not 0.0 <= v <= 100.0}
        if bad:
            raise ValueError(f"success must be a percentage in [0, 100]; got {bad}")
        return {d: out[d] for d in DENSITIES}

    @model_validator(mode="after")
    def _composite_matches(self) -> StreamAnchor:
        from cards.stats import composite

        computed = composite([self.profile[d] for d in DENSITIES])
        if self.composite is not None and abs(self.composite - computed) > 0.01:
            raise ValueError(
                f"anchor composite {self.composite!r} does not match its profile's composite {computed:.4f}; "
                "omit composite to have it computed"
            )
        object.__setattr__(self, "composite", computed)
        return self


StreamKind = Literal["paradigm", "hybrid", "tuning", "new-paradigm"]


class StreamScope(_In):
    """What a stream's cards may do, written in the stream record; the envelope check at review refuses a
    card outside it (navlab's `stream_scope` check). An empty list means no limit on that field."""

    kind: StreamKind = Field(description="'paradigm' (one paradigm), 'hybrid' (combines paradigms), 'tuning' "
                                         "(hyperparameters only) or 'new-paradigm'")
    text: Text = Field(min_length=1, description="the scope in words, as a card's author reads it")
    paradigms: list[Id] = Field(default_factory=list, description="the paradigms a card may train; empty: any")
    keys: list[Text] = Field(default_factory=list, description="config key prefixes a card may change against "
                                                               "its parent ('trainer.', 'reward.'); empty: any free key")
    plugins: bool = Field(default=True, description="whether a card may add plugin code (plugins/*.py)")
    inference_time: bool = Field(default=True, description="whether inference-time cards (a frozen checkpoint "
                                                           "under filters) are in scope")


class StreamSpec(_In):
    """A new research stream: its name, paradigm, optionally its written scope and its anchor profile."""

    name: Id = Field(max_length=48, description="the stream's name, e.g. 'pil-control'; card ids start with it")
    paradigm: Text = Field(min_length=1, max_length=200, description="the learning paradigm, e.g. 'PIL control'")
    description: Text = Field(default="", description="what the stream studies")
    scope: StreamScope | None = Field(default=None, description="what the stream's cards may do; the envelope "
                                                                "check refuses a card outside it")
    anchor: StreamAnchor | None = Field(default=None, description="the anchor profile; it can be set later")


class Stream(_Out):
    name: str
    paradigm: str
    description: str
    scope: StreamScope | None = None
    anchor: StreamAnchor | None
    created_at: str
    card_count: int
    note_ids: list[str]
    proposal_ids: list[str]
    head_hash: str


class StreamNoteSpec(_In):
    """A stream note: a literature synthesis, a resource note, or another note."""

    kind: Literal["synthesis", "resource", "other"] = Field(
        description="'synthesis' (a literature synthesis), 'resource' (a resource note) or 'other'")
    title: Text = Field(min_length=1, max_length=300, description="the note's title")
    text: Text = Field(min_length=1, description="the note, in Markdown")


class StreamNote(_Out):
    note_id: str
    stream: str
    kind: str
    title: str
    text: str
    at: str


class ProposalSpec(_In):
    """The next experiment's proposal: the brainstormer's text, kept verbatim."""

    text: Text = Field(min_length=1, description="the proposal, verbatim")
    consult_id: Id | None = Field(default=None, description="the kkanbu consult it came from, if any")
    author: Text = Field(default="", max_length=200, description="who wrote it (a role or a person)")


class Proposal(_Out):
    proposal_id: str
    stream: str
    text: str
    consult_id: str | None
    author: str
    at: str


# ---------------------------------------------------------------- part 1: header


class CardSpec(_In):
    """A new card's part 1, the header: stream, batch, title, parent, arm, workspace, proposal."""

    stream: Id = Field(description="the stream the card belongs to (it must exist)")
    batch: int = Field(ge=1, le=10_000, description="the batch number within the stream, from 1")
    title: Text = Field(min_length=1, max_length=500, description="a short title: what changes")
    parent: Id = Field(default="anchor", description="a card id, or 'anchor' for the stream's anchor")
    arm: Text = Field(default="", max_length=100, description="the experiment arm, e.g. 'with-kkanbu'; may be empty")
    workspace: Text = Field(default="", max_length=1000, description="the card's workspace, if already known")
    proposal_id: Id | None = Field(default=None, description="the proposal this card transcribes")
    card_id: Id | None = Field(default=None, max_length=64, description="default: '<stream>-b<batch>' (+ '-2', '-3' ... if taken)")


class Header(_Out):
    card_id: str
    stream: str
    batch: int
    arm: str
    parent: str
    title: str
    workspace: str
    proposal_id: str | None


# ---------------------------------------------------------------- parts 2-4: planning


class Motivation(_In):
    """Part 2: why this experiment; what it builds on."""

    text: Text = Field(min_length=1, description="why this experiment, in prose")
    builds_on: list[Id] = Field(default_factory=list, max_length=50, description="prior card ids")
    findings: list[Text] = Field(default_factory=list, max_length=50, description="prior findings it builds on")
    open_question_of: Id | None = Field(default=None, description="card whose part-7 open question this addresses")


class Axis(_In):
    """The single axis the card mutates, from the parent's value to the card's."""

    name: Text = Field(min_length=1, max_length=300, description="the axis, e.g. a config key 'trainer.learning_rate'")
    from_: Text = Field(alias="from", max_length=2000, description="the parent's value")
    to: Text = Field(max_length=2000, description="the card's value")


class SeedPlan(_In):
    """Which seeds are trained and evaluated, and whether one goes first."""

    seeds: list[int] = Field(default_factory=lambda: [0, 1, 2], min_length=1, max_length=20,
                             description="distinct non-negative seeds")
    staged: bool = Field(default=True, description="one seed first, the others unless it craters")

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, value: list[int]) -> list[int]:
        if len(set(value)) != len(value) or any(s < 0 for s in value):
            raise ValueError(f"seeds must be distinct non-negative integers; got {value}")
        return value


class Design(_In):
    """Part 3: the single mutated axis, the parent configuration, the config diff, the seed plan."""

    axis: Axis = Field(description="the single mutated axis")
    parent_config: Text = Field(default="", description="the parent's configuration (a card id or anchor name)")
    config_diff: Text = Field(default="", description="the configuration keys that differ from the parent's")
    seed_plan: SeedPlan = Field(default_factory=SeedPlan, description="seeds; by default 0, 1, 2, staged")


class FalsificationClause(_In):
    """The structured clause: the prediction survives iff `aggregate(metric − reference) comparator threshold`.

    - metric: `composite`; `success_at_density` (needs `density`); `retention_ratio` R = S(0.16)/S(0.04)
      (a fraction; undefined when S(0.04) = 0); `custom` (needs `custom_name`, read from each seed's
      `custom_metrics`).
    - reference: `none` (absolute value), `anchor` (the stream's anchor profile), `parent` (the parent
      card's mean), `matched_control` (the mean of `control_card`). With a reference the compared
      quantity is the difference metric − reference.
    - aggregation: `mean` over seeds; `every_seed` (each seed must satisfy); `ci_lower` (the lower
      95 % bootstrap bound must satisfy; only with > / >=); `ci_upper` (the upper bound; only < / <=).
    """

    prose: Text = Field(min_length=1, description="the clause in words")
    metric: Metric = Field(description="composite, success_at_density, retention_ratio or custom")
    comparator: Comparator = Field(description="how the aggregate compares with the threshold")
    threshold: float = Field(strict=True, allow_inf_nan=False, description="the number compared against (a JSON number)")
    reference: Reference = Field("none", description="what the metric is measured against: none, anchor, parent, "
                                 "matched_control")
    aggregation: Aggregation = Field("mean", description="mean, every_seed, ci_lower (with > / >=) or ci_upper "
                                     "(with < / <=)")
    density: float | None = Field(None, description="the density, only with metric success_at_density")
    custom_name: Id | None = Field(None, description="the custom metric's name, only with metric custom")
    control_card: Id | None = Field(None, description="the control card, only with reference matched_control")

    @model_validator(mode="after")
    def _consistent(self) -> FalsificationClause:
        if self.metric == "success_at_density":
            if self.density is None:
                raise ValueError("metric 'success_at_density' needs 'density', one of " + str(list(DENSITIES)))
            object.__setattr__(self, "density", _check_density(self.density))
        elif self.density is not None:
            raise ValueError(f"'density' is only used with metric 'success_at_density', not {self.metric!r}")
        if (self.metric == "custom") != (self.custom_name is not None):
            raise ValueError("metric 'custom' needs 'custom_name' (and only it uses one)")
        if (self.reference == "matched_control") != (self.control_card is not None):
            raise ValueError("reference 'matched_control' needs 'control_card' (and only it uses one)")
        if self.aggregation == "ci_lower" and self.comparator not in (">", ">="):
            raise ValueError(f"aggregation 'ci_lower' goes with comparator '>' or '>=', not {self.comparator!r}")
        if self.aggregation == "ci_upper" and self.comparator not in ("<", "<="):
            raise ValueError(f"aggregation 'ci_upper' goes with comparator '<' or '<=', not {self.comparator!r}")
        return self


class Expectation(_In):
    """Part 4: the prediction and its falsification clause."""

    prediction: Text = Field(min_length=1, description="what you expect to happen, in prose")
    clause: FalsificationClause = Field(description="the structured clause the verdict is computed from")


# ---------------------------------------------------------------- part 5: results


class FrozenCheckpointRef(_In):
    """The frozen checkpoint an inference-time card evaluated: another card's seed, by its hash."""

    card_id: Id = Field(description="the card whose checkpoint was reused")
    seed: int = Field(ge=0, description="that card's seed")
    checkpoint_hash: str = Field(pattern=HEX_HASH, description="lower-case hex, 16-128 digits")


class Provenance(_In):
    """Where results came from: the evaluation job, the checkpoint, the evaluation configuration, and
    for an inference-time card the frozen checkpoint it reused (absent on trained results and old cards);
    the exported policy's hash for a plugin card; the operator's unjailed switch when it was on."""

    job_id: Id = Field(description="the evaluation job")
    checkpoint_hash: str = Field(pattern=HEX_HASH, description="lower-case hex, 16-128 digits")
    eval_config_hash: str = Field(pattern=HEX_HASH, description="lower-case hex, 16-128 digits")
    frozen_checkpoint: FrozenCheckpointRef | None = None
    policy_export_hash: str | None = Field(None, pattern=HEX_HASH, description="sha256 of the exported policy that "
                                           "was evaluated (a card with plugins; absent otherwise)")
    unjailed: str | None = Field(None, max_length=2000, description="set when the operator ran the job without the "
                                 "sandbox (NODRIFT_ALLOW_UNJAILED=1): why")
    sweep: Literal["report", "search"] | None = Field(None, description="which sweep the counts are from: 'report' "
                                                     "(forests no agent has seen, the lab's held-out seed) or "
                                                     "'search' (the pinned forests agents use); absent on results "
                                                     "from a lab made before the report sweep: the search sweep")
    report_forests_hash: str | None = Field(None, pattern=HEX_HASH, description="sha256 of the report sweep's "
                                            "forests (results on the report sweep)")
    search_composite: float | None = Field(None, ge=0.0, le=100.0, description="the same policy's composite on the "
                                           "search sweep (results on the report sweep): the gap to the card's "
                                           "composite is selection optimism")

    @property
    def on_sweep(self) -> str:
        """'report' or 'search' (results recorded before the report sweep existed were on the search sweep)."""
        return self.sweep or "search"


class DensityOutcome(_In):
    """Episode counts at one density for one seed."""

    density: float = Field(description="one of the six evaluation densities (trees / m²)")
    episodes: int = Field(ge=1, le=1_000_000, description="episodes run at this density")
    success: int = Field(ge=0, description="episodes that reached the goal")
    collision: int = Field(default=0, ge=0, description="episodes that ended in a collision")
    timeout: int = Field(default=0, ge=0, description="episodes that ran out of time")
    fall: int = Field(default=0, ge=0, description="episodes in which the robot fell")

    @model_validator(mode="after")
    def _counts(self) -> DensityOutcome:
        object.__setattr__(self, "density", _check_density(self.density))
        total = self.success + self.collision + self.timeout + self.fall
        if total > self.episodes:
            raise ValueError(
                f"at density {self.density}: success+collision+timeout+fall = {total} exceeds episodes {self.episodes}"
            )
        return self

    @property
    def success_pct(self) -> float:
        return 100.0 * self.success / self.episodes


class SeedResult(_In):
    """One seed's evaluation sweep: all six densities, plus optional named custom metrics."""

    seed: int = Field(ge=0, description="the seed evaluated")
    densities: list[DensityOutcome] = Field(description="one entry per evaluation density, all six")
    custom_metrics: dict[Id, float] = Field(default_factory=dict, max_length=50,
                                            description="named extra metrics, for a clause with metric custom")

    @model_validator(mode="after")
    def _sweep(self) -> SeedResult:
        got = sorted(d.density for d in self.densities)
        if got != sorted(DENSITIES):
            raise ValueError(f"densities must be exactly the sweep {list(DENSITIES)} once each; got {got}")
        object.__setattr__(self, "densities", sorted(self.densities, key=lambda d: d.density))
        return self


class SeedRecord(_Out):
    seed: int
    densities: list[DensityOutcome]
    custom_metrics: dict[str, float]
    composite: float
    provenance: Provenance
    at: str


class Interval(_Out):
    low: float
    high: float


class MetricSummary(_Out):
    """One metric over the recorded seeds."""

    metric: str
    per_seed: dict[int, float]
    mean: float
    bootstrap_ci: Interval | None
    t_ci: Interval | None


class Statistics(_Out):
    """Composite statistics over seeds (see `cards.stats` for exactly what is resampled)."""

    n_seeds: int
    seeds: list[int]
    per_density_mean: dict[float, float]
    composite: MetricSummary
    composite_std: float = Field(description="population standard deviation of the seed composites")
    clause_metric: MetricSummary | None
    bootstrap_resamples: int
    bootstrap_seed: int


class VerdictReport(_Out):
    """The computed verdict and why; no API sets it."""

    verdict: Verdict
    reason: str
    value: float | None = None
    reference_value: float | None = None
    seeds_used: list[int] = Field(default_factory=list)
    seeds_planned: list[int] = Field(default_factory=list)


class Note(_Out):
    note_id: str
    kind: Literal["build", "debug"]
    text: str
    job_id: str | None
    at: str


class NoteSpec(_In):
    """A build or debug note on a card."""

    kind: Literal["build", "debug"] = Field(description="'build' or 'debug'")
    text: Text = Field(min_length=1, description="the note")
    job_id: Id | None = Field(default=None, description="the job it is about, if any")


ResultClass = Literal["trained", "inference-time"]
RESULT_CLASSES: tuple[str, ...] = ("trained", "inference-time")


class Launch(_Out):
    job_id: str
    at: str
    result_class: ResultClass | None = None


class SweepGap(_Out):
    """Which sweep a card's results are on and, on the report sweep, the search sweep's composite beside it.

    ``gap`` = search − report composite (mean over the seeds that have both): how much better the policy
    looks on the forests agents tune on than on forests none has seen — selection optimism."""

    sweep: Literal["report", "search", "mixed"] = Field(description="'report', 'search' (a lab made before the "
                                                        "report sweep) or 'mixed' (seeds on both)")
    report_composite_mean: float | None = None
    search_composite_mean: float | None = None
    gap: float | None = Field(None, description="search − report composite, in points")
    note: str = ""


class Results(_Out):
    """Part 5."""

    seeds: list[SeedRecord] = Field(default_factory=list)
    statistics: Statistics | None = None
    sweeps: SweepGap | None = Field(None, description="the sweep the results are on and the search–report gap")
    narrative: str | None = None
    verdict: VerdictReport | None = None
    build_notes: list[Note] = Field(default_factory=list)
    debug_notes: list[Note] = Field(default_factory=list)


# ---------------------------------------------------------------- parts 6-7


class Finding(_In):
    """One finding: what was found, and the measurement that shows it."""

    statement: Text = Field(min_length=1, description="what was found")
    evidence: Text = Field(min_length=1, description="what was measured: numbers, plots, probe output paths")


class AnalysisRound(_In):
    """Part 6, one of three rounds: question asked, probes run, findings apart from interpretation."""

    round: int = Field(ge=1, le=3, description="1, 2 or 3, written in order")
    question: Text = Field(min_length=1, description="the question this round asks")
    consult_id: Id | None = Field(default=None, description="the kkanbu consult that shaped the question, if any")
    probes: list[Text] = Field(default_factory=list, max_length=50, description="the probes and diagnostics run")
    findings: list[Finding] = Field(min_length=1, max_length=50, description="what was found, with evidence")
    interpretation: Text = Field(min_length=1, description="the proposed mechanism")


class Promotion(_In):
    """A diagnostic proposed for the shared toolkit."""

    name: Text = Field(min_length=1, max_length=200, description="the diagnostic's registered name")
    description: Text = Field(min_length=1, description="what it measures and why every card should run it")


class Register(_In):
    """Part 7: the register turn; closes the card."""

    open_question: Text = Field(min_length=1, description="the question this card leaves open")
    next_direction: Text = Field(min_length=1, description="what the next card should try")
    promotions: list[Promotion] = Field(default_factory=list, max_length=20,
                                        description="diagnostics proposed for the shared toolkit")
    consult_id: Id | None = Field(default=None, description="the kkanbu consult behind the next direction, if any")


class AmendmentSpec(_In):
    """A later correction of one text field, kept beside the original."""

    field: str = Field(description="e.g. 'motivation.text', 'expectation.prediction', 'analysis.2.interpretation'")
    corrected: Text = Field(min_length=1, description="the corrected text")
    reason: Text = Field(min_length=1, description="why the original was wrong")


class Amendment(_Out):
    event_n: int
    field: str
    original: str
    corrected: str
    reason: str
    at: str


class Card(_Out):
    """A card as the projection of its events."""

    card_id: str
    stage: Stage
    header: Header
    motivation: Motivation | None = None
    design: Design | None = None
    expectation: Expectation | None = None
    planning_hash: str | None = None
    frozen_at: str | None = None
    launches: list[Launch] = Field(default_factory=list)
    result_class: ResultClass = Field("trained", description="set by the first launch: 'inference-time' when the "
                                      "card evaluates a frozen checkpoint under filters and trains nothing")
    results: Results = Field(default_factory=Results)
    analysis: list[AnalysisRound] = Field(default_factory=list)
    register_turn: Register | None = None
    amendments: list[Amendment] = Field(default_factory=list)
    created_at: str
    updated_at: str
    event_count: int
    head_hash: str


# ---------------------------------------------------------------- events, queries, reports


class Event(_Out):
    """One stored event; `hash = sha256(prev_hash || canonical_json(body))`."""

    subject: str
    n: int
    kind: str
    at: str
    payload: dict[str, Any]
    prev_hash: str
    hash: str


class CardSummary(_Out):
    card_id: str
    stream: str
    batch: int
    arm: str
    title: str
    stage: Stage
    verdict: Verdict | None
    composite_mean: float | None
    n_seeds: int
    updated_at: str


class CardPage(_Out):
    items: list[CardSummary]
    next_cursor: str | None = Field(description="pass as cursor= to get the next page; null when done")


class SearchHit(_Out):
    subject: str
    kind: str
    event_n: int
    snippet: str


class SearchPage(_Out):
    items: list[SearchHit]
    next_cursor: str | None = Field(description="pass as cursor= to get the next page; null when done")


class LineageStep(_Out):
    card_id: str
    title: str
    stage: Stage
    open_question: str | None = Field(description="this card's part-7 open question, if registered")
    led_to: str | None = Field(description="the next card in the chain")
    via: Literal["open_question_of", "parent", "start"]


class Lineage(_Out):
    card_id: str
    steps: list[LineageStep] = Field(description="oldest first; the last step is the card itself")


class ProgressionRow(_Out):
    batch: int
    card_id: str
    arm: str
    axis: str
    stage: Stage
    n_seeds: int
    composite_mean: float | None
    composite_std: float | None
    ci_low: float | None
    ci_high: float | None
    reference: str
    reference_composite: float | None
    delta: float | None
    verdict: Verdict | None
    result_class: ResultClass = Field("trained", description="'inference-time' rows are ranked apart from trained "
                                      "ones: a filter over a frozen checkpoint is not a trained result")
    mix_with_trained: bool = Field(False, description="an inference-time card that asked to be ranked with trained ones")

    @property
    def ranked_apart(self) -> bool:
        return self.result_class == "inference-time" and not self.mix_with_trained


class Progression(_Out):
    stream: str
    anchor_composite: float | None
    rows: list[ProgressionRow]


class VerifyProblem(_Out):
    subject: str
    event_n: int | None
    problem: Literal[
        "hash_mismatch", "chain_break", "sequence_gap", "missing_trigger", "anchor_mismatch",
        "anchor_missing", "anchor_file_broken", "cache_mismatch", "planning_hash_mismatch", "bad_payload",
        "binding_mismatch", "binding_missing",
    ]
    detail: str


class VerifyReport(_Out):
    ok: bool
    subjects_checked: int
    events_checked: int
    anchors_checked: int
    problems: list[VerifyProblem]
    first_broken: dict[str, int] = Field(default_factory=dict, description="subject -> first broken event n")


class Export(_Out):
    """A card or stream rendered as JSON or Markdown."""

    format: Literal["json", "markdown"]
    filename: str
    content: str

"""``kkanbu_answer``: the five steps (docs/architecture.md §6; the paper's appendix A.4).

1–2. ``retrieve`` (retrieval.py). 3. Generation of ``{answer, llm_confidence,
uncertainty_reasoning}`` through the chain: the caller's LLM (MCP sampling), the configured
OpenAI-compatible endpoint, then the deterministic grounded answerer. 4. Confidence = min(graph,
LLM); below ``flag_threshold`` the answer is flagged with its uncertainty reasoning. 5. The exchange
is appended to the session and recorded in the advice ledger (with the snapshot hash if frozen).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from typing import Any

from sqlstore import canonical_json

from . import validate as V
from .curious import expire_answer_sessions
from .llm import (DeterministicGenerator, GenerationRequest, arun_chain, as_generators,
                  extract_json, run_chain, text_value, unit_value)
from .models import AnswerResult, ContextBundle, ContextNode
from .records import ProfileRecords
from .retrieval import FORMAT, retrieve, term_hits

HISTORY_TURNS = 6  #: previous exchanges of the session sent as chat history

SYSTEM = ("You are kkanbu, the research-taste oracle of one researcher. You answer other agents' "
          "questions in that researcher's voice, using only the stances you are given.\n" + FORMAT)


@dataclass
class Plan:
    question: str
    session_id: str | None
    bundle: ContextBundle
    request: GenerationRequest
    note: str = ""


def parse_answer(text: str) -> dict:
    obj = extract_json(text)
    return {"answer": text_value(obj, "answer"),
            "llm_confidence": unit_value(obj, "llm_confidence"),
            "uncertainty_reasoning": text_value(obj, "uncertainty_reasoning", required=False)}


def prepare(profile: ProfileRecords, question: str, session_id: str | None, dry: bool = False) -> Plan:
    question = V.question(question)
    history: list[dict] = []
    note = ""
    if session_id is not None:
        sess = profile.session(session_id, kind="answer")
        idle = (_dt.datetime.fromisoformat(profile.store.clock())
                - _dt.datetime.fromisoformat(sess.last_at)).total_seconds()
        if sess.status != "open" or idle >= profile.config.session_ttl_s:
            note = (f"session {session_id!r} had expired ({sess.status if sess.status != 'open' else 'idle'}); "
                    "continued in a new session")
            session_id = None
    if session_id is not None:
        turns = profile.session_turns(session_id)
        for t in turns[-2 * HISTORY_TURNS:]:
            history.append({"role": "user" if t["speaker"] == "question" else "assistant",
                            "content": t["content"]})
    bundle = retrieve(profile, question)
    msg = f"{bundle.prompt}\n\n# Question\n{question}"
    req = GenerationRequest(purpose="answer", system=SYSTEM,
                            messages=tuple(history + [{"role": "user", "content": msg}]),
                            expected_keys=("answer", "llm_confidence", "uncertainty_reasoning"),
                            max_tokens=profile.config.max_tokens)
    return Plan(question, session_id, bundle, req, note)


# --- the deterministic grounded answerer -----------------------------------------------------------
def grounded_answer(bundle: ContextBundle) -> dict:
    """Speak from the retrieved stances: first person, content + why, tensions named.
    llm_confidence = directness: 0.15 + 0.75 × (share of question terms the best direct match covers),
    halved when the best match is low-confidence; 0.1 when nothing matched."""
    direct = [n for n in bundle.nodes if n.direct]
    if not direct:
        return {"answer": "My profile holds no stance that speaks to this question, so I will not "
                          "guess; ask the person, or rephrase in terms of what the result would show.",
                "llm_confidence": 0.1,
                "uncertainty_reasoning": "no stance matched the question's terms "
                                         f"({', '.join(bundle.terms) or 'none'})"}
    terms = bundle.terms or bundle.expanded_terms
    best = max(direct[:3], key=lambda n: (len(term_hits(terms, f"{n.content} {n.why}")), n.score))
    hits = term_hits(terms, f"{best.content} {best.why}")
    directness = len(hits) / len(terms) if terms else 0.0
    llm_conf = 0.15 + 0.75 * directness
    if best.low_confidence:
        llm_conf /= 2
    by_id = {n.id: n for n in bundle.nodes}
    lead = [best] + [n for n in direct if n.id != best.id][:2]
    parts = []
    for i, n in enumerate(lead):
        opener = ("I'm less sure here, but " if n.low_confidence else
                  "Where I stand: " if i == 0 else "And: ")
        why = f", because {_lower_first(n.why.rstrip('.'))}" if n.why else ""
        parts.append(f"{opener}{_lower_first(n.content.rstrip('.')) if opener != 'Where I stand: ' else n.content.rstrip('.')}{why}.")
    lead_ids = {n.id for n in lead}
    tensions = [e for e in bundle.edges if e.relation_type in ("challenges", "contradicts")
                and (e.source_id in lead_ids or e.target_id in lead_ids)]
    for e in tensions[:1]:
        other = by_id[e.source_id if e.target_id in lead_ids else e.target_id]
        parts.append(f"I hold that in tension with another conviction — {_lower_first(other.content.rstrip('.'))} "
                     f"— and weigh the better-supported one ({max(other.confidence, best.confidence):.2f}) more.")
    missing = [t for t in bundle.terms if t not in
               {h for n in direct for h in term_hits(bundle.terms, f'{n.content} {n.why}')}]
    reasons = []
    if missing:
        reasons.append(f"no stance speaks to: {', '.join(missing[:8])}")
    low = [n.id for n in lead if n.low_confidence]
    if low:
        reasons.append(f"rests on low-confidence stances {', '.join(low)}")
    if tensions:
        reasons.append("the stances used are in tension (" + ", ".join(
            f"{e.source_id} {e.relation_type} {e.target_id}" for e in tensions[:3]) + ")")
    reasons.append("deterministic answer assembled from the stances, without an LLM")
    return {"answer": " ".join(parts), "llm_confidence": round(min(llm_conf, 1.0), 4),
            "uncertainty_reasoning": "; ".join(reasons)}


def _lower_first(s: str) -> str:
    first = s.split(" ", 1)[0]
    return s if first == "I" or first.startswith("I'") or (len(first) > 1 and first.isupper()) \
        else s[:1].lower() + s[1:]


def _chain(profile: ProfileRecords, plan: Plan, llm: Any) -> list:
    gens = as_generators(llm, timeout_s=profile.config.llm_timeout_s)
    return gens + [DeterministicGenerator(lambda _req: grounded_answer(plan.bundle))]


def finalize(profile: ProfileRecords, plan: Plan, outcome, role: str, stream: str,
             distilled: list[str]) -> AnswerResult:
    cfg = profile.config
    v = outcome.value
    gconf = plan.bundle.graph_confidence
    conf = round(min(gconf, v["llm_confidence"]), 4)
    flagged = conf < cfg.flag_threshold
    reasoning = v["uncertainty_reasoning"]
    if flagged:
        why_low = ("graph confidence" if gconf <= v["llm_confidence"] else "LLM confidence")
        reasoning = (f"FLAGGED for review: confidence {conf:.2f} < {cfg.flag_threshold:.2f} "
                     f"(limited by {why_low}). " + reasoning)
    node_ids = [n.id for n in plan.bundle.nodes]
    seed_ids = [n.id for n in plan.bundle.nodes if n.direct]
    s = profile.store
    with s.tx():
        sid = plan.session_id
        if sid is None:
            sid = profile.start_session("answer", role=role, stream=stream).id
        profile.append_turns(sid, [("question", plan.question, {}),
                                    ("answer", v["answer"], {"confidence": conf,
                                                             "node_ids": node_ids})])
        cur = s.conn.execute(
            "INSERT INTO ledger (profile, snapshot_hash, session_id, role, stream, question, answer, "
            "llm_confidence, graph_confidence, confidence, flagged, uncertainty_reasoning, node_ids, "
            "seed_ids, generator, attempts, created_at) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
            (profile.ledger_profile, profile.snapshot_hash, sid, str(role)[:80], str(stream)[:200],
             plan.question, v["answer"], v["llm_confidence"], gconf, conf, int(flagged), reasoning,
             canonical_json(node_ids), canonical_json(seed_ids), outcome.generator,
             canonical_json([a.model_dump() for a in outcome.attempts]), s.clock()))
        ledger_id = cur.lastrowid
    return AnswerResult(
        ledger_id=ledger_id, profile=profile.name, session_id=sid, snapshot_hash=profile.snapshot_hash,
        question=plan.question, answer=v["answer"], llm_confidence=v["llm_confidence"],
        graph_confidence=gconf, confidence=conf, flagged=flagged, threshold=cfg.flag_threshold,
        uncertainty_reasoning=reasoning, node_ids=node_ids, seed_ids=seed_ids,
        generator=outcome.generator, attempts=outcome.attempts, distilled_sessions=distilled,
        session_note=plan.note)


def answer(profile: ProfileRecords, question: str, session_id: str | None, *, role: str = "",
           stream: str = "", llm: Any = None) -> AnswerResult:
    plan = prepare(profile, question, session_id)
    distilled = expire_answer_sessions(profile)
    outcome = run_chain(_chain(profile, plan, llm), plan.request, parse_answer)
    return finalize(profile, plan, outcome, role, stream, distilled)


async def answer_async(profile: ProfileRecords, question: str, session_id: str | None, *,
                       role: str = "", stream: str = "", llm: Any = None) -> AnswerResult:
    plan = prepare(profile, question, session_id)
    distilled = expire_answer_sessions(profile)
    outcome = await arun_chain(_chain(profile, plan, llm), plan.request, parse_answer)
    return finalize(profile, plan, outcome, role, stream, distilled)


__all__ = ["answer", "answer_async", "prepare", "grounded_answer", "parse_answer", "ContextNode"]

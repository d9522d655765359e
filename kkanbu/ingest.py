"""``kkanbu_ingest``: extract candidate stances from a document (text or Markdown) as pending
proposals. The LLM path uses the distillation format; the deterministic fallback keeps sentences
that carry a stance cue ("I believe", "should", "never", "matters", "because", ...), reads the type
from cues, takes a 'because' clause or the next sentence as the why, and skips near-duplicates of
nodes the profile already holds (stem Jaccard ≥ 0.6)."""

from __future__ import annotations

import re
from typing import Any

from . import validate as V
from .curious import DISTILL_SYSTEM, propose_via_chain
from .errors import InvalidQuestionError
from .llm import GenerationRequest
from .models import ProposalResult
from .text import jaccard, sentences, stems
from .records import ProfileRecords

STANCE = re.compile(r"\b(i believe|i think|i care|i value|i prefer|i distrust|i trust|we should|"
                    r"should|must|never|always|matters?|worth|only if|real result|i want|"
                    r"the point is|what counts|i refuse|i insist|because)\b", re.I)
PATTERN = re.compile(r"\b(whenever|usually|every time|i tend to|habit|first thing|always)\b", re.I)
VALUE = re.compile(r"\b(i care|i value|matters?|what counts|real|the point is|i want)\b", re.I)
PREFERENCE = re.compile(r"\b(i prefer|i'd rather|i like)\b", re.I)


def deterministic_extract(profile: ProfileRecords, document: str, max_nodes: int) -> tuple[dict, list[str]]:
    existing = [stems(f"{n.content}") for n in profile.nodes(status=None)
                if n.status in ("active", "pending")]
    lines = [ln for ln in document.splitlines() if not ln.lstrip().startswith(("```", "|"))]
    sents = [s for s in sentences("\n".join(lines)) if len(s) >= 25]
    nodes, skipped, seen = [], [], []
    for i, s in enumerate(sents):
        if not (STANCE.search(s) or PATTERN.search(s)):
            continue
        st = stems(s)
        if any(jaccard(st, e) >= 0.6 for e in existing + seen):
            skipped.append(s[:120])
            continue
        content, why = s, ""
        m = re.search(r"\b(because|since)\b(.*)", s, re.I)
        if m and len(m.group(2).strip()) > 10:
            content, why = s[: m.start()].rstrip(" ,;—-"), m.group(2).strip().rstrip(".")
        elif i + 1 < len(sents) and not STANCE.search(sents[i + 1]):
            why = sents[i + 1]
        nt = ("pattern" if PATTERN.search(s) else "preference" if PREFERENCE.search(s)
              else "value" if VALUE.search(s) else "reasoning")
        nodes.append({"content": content[: V.MAX_CONTENT_CHARS], "why": why[: V.MAX_WHY_CHARS],
                      "node_type": nt, "confidence": 0.6})
        seen.append(st)
        if len(nodes) >= max_nodes:
            break
    return {"nodes": nodes, "edges": []}, skipped


def _prepared(profile: ProfileRecords, document: str, title: str, max_nodes: int):
    """The checked document and title, the deterministic extraction (the chain's fallback) and what it skipped."""
    document = V.question(document, "document", V.MAX_DOCUMENT_BYTES)
    title = V.text(title or "untitled", "title", 200)
    if not isinstance(max_nodes, int) or not 1 <= max_nodes <= 50:
        raise InvalidQuestionError(f"max_nodes {max_nodes!r} must be an integer in 1..50")
    fallback, skipped = deterministic_extract(profile, document, max_nodes)
    return document, title, fallback, skipped


def _request(document: str, title: str) -> GenerationRequest:
    return GenerationRequest(purpose="ingest", system=DISTILL_SYSTEM.replace(
        "Distil the interview", "Extract from the document the researcher's stances, as"),
        messages=({"role": "user", "content": f"# Document: {title}\n{document}"},),
        expected_keys=("nodes", "edges"), max_tokens=1200)


def ingest_request(profile: ProfileRecords, document: str, title: str = "",
                   max_nodes: int = 12) -> GenerationRequest | None:
    """The ``GenerationRequest`` the next ``ingest`` of `document` would send; None where it sends
    none (no sentence carries a stance cue). For a server that samples the client's LLM before the
    tool body runs; pass the reply back as ``llm=PresampledGenerator(text, request_digest=request.digest())``.
    Writes nothing."""
    document, title, fallback, _ = _prepared(profile, document, title, max_nodes)
    return _request(document, title) if fallback["nodes"] else None


def ingest(profile: ProfileRecords, document: str, title: str = "", llm: Any = None,
           max_nodes: int = 12) -> ProposalResult:
    profile.require_writable("ingest")
    document, title, fallback, skipped = _prepared(profile, document, title, max_nodes)
    if not fallback["nodes"]:
        return ProposalResult(profile=profile.name, nodes=[], edges=[], generator="deterministic",
                              attempts=[], skipped=skipped or ["no sentence carries a stance cue"])
    res = propose_via_chain(profile, _request(document, title), fallback, f"kkanbu_ingest:{title}",
                            {"document": title}, llm)
    return res.model_copy(update={"skipped": skipped})

"""Every knob of retrieval, answering and interviewing in one object (never mutated)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KkanbuConfig:
    # retrieval
    seeds: int = 8                 #: BM25 direct matches kept as BFS seeds
    depth: int = 2                 #: BFS depth from the seeds
    decay: float = 0.5             #: score multiplier per hop (times the edge weight)
    expansion_weight: float = 0.5  #: weight of related-term (expansion) matches vs original terms
    max_query_terms: int = 10      #: original question terms searched (rarest kept)
    max_expansion_terms: int = 16  #: related terms searched
    expansion_doc_budget: int = 10000  #: summed document frequency allowed for related terms
    max_context_nodes: int = 24    #: nodes rendered into the prompt
    max_neighbours_per_node: int = 64  #: BFS fan-out cap per node (hubs in huge graphs)
    low_confidence: float = 0.6    #: nodes below this are tagged [low confidence]
    # answering
    flag_threshold: float = 0.5    #: fused confidence below this flags the answer
    max_tokens: int = 700
    llm_timeout_s: float = 60.0
    session_ttl_s: float = 1800.0  #: an answer session idle this long expires
    distill_min_turns: int = 3     #: an expired session with at least this many turns is distilled
    # curious
    curious_depth: int = 3         #: person replies after which the interview is distilled
    curious_retries: int = 2       #: questions the gatekeeper may reject before the fallback asks
    # audit
    audit_node_overlap: float = 0.3      #: Jaccard of node sets for two answers to be compared
    audit_question_similarity: float = 0.3  #: Jaccard of question stems for verdict comparison

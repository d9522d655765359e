"""Steps 1–2 of answering: selective retrieval and context assembly (no LLM).

1. Keywords of the question (stopwords dropped) are searched with SQLite FTS5 BM25 over ``content``
   and ``why`` (``porter`` stemming in the index), restricted to the profile's active nodes. The
   related-term expansion of ``kkanbu.text`` is searched as a second query whose normalised scores
   count ``expansion_weight`` (0.5). The best ``seeds`` nodes are the direct matches.
2. The seeds are expanded by BFS to ``depth`` (2) over in- and out-edges of the networkx graph; a
   neighbour scores ``parent score × decay × edge weight`` (best path kept).
3. The bundle is rendered identity-first (value → pattern → preference → reasoning → observation →
   the rest), direct matches apart from neighbours, with a relationship map, ``[low confidence]``
   tags and a voice directive.

Graph confidence = (score-weighted mean confidence of the direct matches) × (0.5 + 0.5 × coverage),
where coverage is the share of question keywords that some direct match contains (directly or by a
related term). With no direct match it is 0.
"""

from __future__ import annotations


from .graph import neighbours
from .models import IDENTITY_ORDER, ContextBundle, ContextEdge, ContextNode
from .text import RELATED, expand, matches, query_terms, stem, stems
from .records import ProfileRecords

_BM25 = ("SELECT n.id, bm25(nodes_fts, 1.0, 0.6) AS r FROM nodes_fts JOIN nodes n ON n.rid = "
         "nodes_fts.rowid WHERE nodes_fts MATCH ? AND n.profile = ? AND n.status = 'active' "
         "ORDER BY r LIMIT ?")

VOICE = ("Answer in the first person, as this researcher, from the stances above: reason from their "
         "'why', not only their wording. Be definitive where confidence is high and hedged where it is "
         "low; never state [low confidence] material as firm. Where stances pull against each other, "
         "say which you weigh more and why. If the stances do not address the question, say so and "
         "give a low llm_confidence.")
FORMAT = ('Reply with one JSON object and nothing else: {"answer": "<your answer>", '
          '"llm_confidence": <number in [0, 1]: how well the stances support this answer>, '
          '"uncertainty_reasoning": "<what is uncertain and why>"}')


def _fts_query(terms: list[str]) -> str:
    return " OR ".join(f'"{t}"' for t in terms)


def _search(profile: ProfileRecords, terms: list[str], limit: int) -> dict[str, float]:
    if not terms:
        return {}
    rows = profile.store.q(_BM25, (_fts_query(terms), profile.name, limit))
    if not rows:
        return {}
    best = -rows[0][1] or 1e-9
    return {nid: (-r) / best for nid, r in rows}


def _doc_freq(profile: ProfileRecords, term: str) -> int:
    return profile.store.q("SELECT count(*) FROM nodes_fts WHERE nodes_fts MATCH ?",
                           (f'"{term}"',))[0][0]


def budget_terms(profile: ProfileRecords, terms: list[str], expanded: list[str]) -> tuple[list[str], list[str]]:
    """Bound the BM25 work (it grows with matched rows × query terms): terms absent from the index
    are dropped; at most ``max_query_terms`` original terms are kept (rarest first); expansion terms
    are taken in table order (closest relatives first) while their summed document frequency stays
    within ``expansion_doc_budget``, at most ``max_expansion_terms`` of them."""
    cfg = profile.config
    df = {t: _doc_freq(profile, t) for t in dict.fromkeys(terms + expanded)}
    orig = [t for t in terms if df[t]]
    if len(orig) > cfg.max_query_terms:
        keep = set(sorted(orig, key=lambda t: (df[t], t))[: cfg.max_query_terms])
        orig = [t for t in orig if t in keep]
    extra, total = [], 0
    for t in expanded:
        if df[t] and len(extra) < cfg.max_expansion_terms and total + df[t] <= cfg.expansion_doc_budget:
            extra.append(t)
            total += df[t]
    return orig, extra


def search_seeds(profile: ProfileRecords, terms: list[str], expanded: list[str]) -> dict[str, float]:
    cfg = profile.config
    terms, expanded = budget_terms(profile, terms, expanded)
    base = _search(profile, terms, cfg.seeds * 4)
    extra = _search(profile, expanded, cfg.seeds * 4)
    scores = dict(base)
    for nid, s in extra.items():
        scores[nid] = scores.get(nid, 0.0) + cfg.expansion_weight * s
    ranked = sorted(scores.items(), key=lambda kv: (-kv[1], kv[0]))[: cfg.seeds]
    top = ranked[0][1] if ranked else 1.0
    return {nid: round(s / top, 6) for nid, s in ranked}


def bfs(g, seeds: dict[str, float], depth: int, decay: float, cap: int) -> dict[str, tuple[float, int]]:
    """Best (score, depth) per node reached from ``seeds`` within ``depth`` hops (graph first)."""
    best = {n: (s, 0) for n, s in seeds.items() if n in g}
    frontier = dict(best)
    for d in range(1, depth + 1):
        nxt: dict[str, tuple[float, int]] = {}
        for node, (score, _) in sorted(frontier.items()):
            for nb, _eid, _rel, w in neighbours(g, node, cap):
                s = score * decay * w
                if s > best.get(nb, (0.0, 0))[0] and s > nxt.get(nb, (0.0, 0))[0]:
                    nxt[nb] = (s, d)
        for nb, v in nxt.items():
            if v[0] > best.get(nb, (0.0, 0))[0]:
                best[nb] = v
        frontier = nxt
    return best


def retrieve(profile: ProfileRecords, question: str) -> ContextBundle:
    cfg = profile.config
    terms = query_terms(question)
    expanded = expand(terms)
    seeds = search_seeds(profile, terms, expanded)
    g = profile.graph()
    reached = bfs(g, seeds, cfg.depth, cfg.decay, cfg.max_neighbours_per_node)
    direct = [n for n in sorted(seeds, key=lambda n: (-seeds[n], n)) if n in g]
    rest = sorted((n for n in reached if n not in seeds), key=lambda n: (-reached[n][0], n))
    chosen = (direct + rest)[: cfg.max_context_nodes]
    rows = {}
    if chosen:
        rows = {r[0]: r for r in profile.store.q(
            f"SELECT id, node_type, content, why, confidence FROM nodes WHERE profile = ? AND id IN "
            f"({', '.join('?' * len(chosen))})", [profile.name, *chosen])}
    nodes = [ContextNode(id=n, node_type=rows[n][1], content=rows[n][2], why=rows[n][3],
                         confidence=rows[n][4], score=round(reached[n][0], 6), direct=n in seeds,
                         depth=reached[n][1], low_confidence=rows[n][4] < cfg.low_confidence)
             for n in chosen if n in rows]
    ids = {n.id for n in nodes}
    edges = sorted((ContextEdge(source_id=u, target_id=v, relation_type=d["relation_type"],
                                weight=d["weight"])
                    for n in sorted(ids) for _, v, d in g.out_edges(n, data=True) if v in ids
                    for u in (n,)), key=lambda e: (e.source_id, e.target_id, e.relation_type))
    if edges:
        ctx = dict(((r[0], r[1], r[2]), r[3]) for r in profile.store.q(
            f"SELECT source_id, target_id, relation_type, context FROM edges WHERE profile = ? AND "
            f"status = 'active' AND source_id IN ({', '.join('?' * len(ids))})",
            [profile.name, *sorted(ids)]))
        edges = [e.model_copy(update={"context": ctx.get((e.source_id, e.target_id,
                                                           e.relation_type), "")}) for e in edges]
    gconf, coverage = graph_confidence(terms, [n for n in nodes if n.direct])
    bundle = ContextBundle(question=question, terms=terms, expanded_terms=expanded, nodes=nodes,
                           edges=edges, graph_confidence=gconf, coverage=coverage, prompt="")
    return bundle.model_copy(update={"prompt": render(bundle)})


def term_hits(terms: list[str], text: str) -> list[str]:
    """The question terms that ``text`` contains, directly (by stem) or by a related term."""
    have = stems(text)
    return [t for t in terms if matches(t, have) or any(
        matches(r, have) for r in RELATED.get(t, ()) + RELATED.get(stem(t), ()))]


def graph_confidence(terms: list[str], direct: list[ContextNode]) -> tuple[float, float]:
    if not direct:
        return 0.0, 0.0
    total = sum(n.score for n in direct) or 1.0
    mean_conf = sum(n.score * n.confidence for n in direct) / total
    covered = set()
    for n in direct:
        covered.update(term_hits(terms, f"{n.content} {n.why}"))
    coverage = len(covered) / len(terms) if terms else 0.0
    return round(mean_conf * (0.5 + 0.5 * coverage), 4), round(coverage, 4)


def _group(nodes: list[ContextNode]) -> list[tuple[str, list[ContextNode]]]:
    order = {t: i for i, t in enumerate(IDENTITY_ORDER)}
    types = sorted({n.node_type for n in nodes}, key=lambda t: order.get(t, 99))
    return [(t, [n for n in nodes if n.node_type == t]) for t in types]


def _line(n: ContextNode) -> str:
    tag = " [low confidence]" if n.low_confidence else ""
    why = f" — because {n.why}" if n.why else " — (no reason recorded)"
    return f"- [{n.id}] (confidence {n.confidence:.2f}){tag} {n.content}{why}"


def render(bundle: ContextBundle) -> str:
    """The structured context prompt of step 2 (deterministic for a given bundle)."""
    out = ["# The researcher's stances relevant to the question", ""]
    direct = [n for n in bundle.nodes if n.direct]
    near = [n for n in bundle.nodes if not n.direct]
    out.append("## Direct matches")
    if not direct:
        out.append("(none: no stance matches the question's words)")
    for t, group in _group(direct):
        out.append(f"### {t}")
        out += [_line(n) for n in group]
    if near:
        out += ["", "## Neighbouring context (reached through the graph)"]
        for t, group in _group(near):
            out.append(f"### {t}")
            out += [_line(n) for n in group]
    if bundle.edges:
        out += ["", "## Relationship map"]
        for e in bundle.edges:
            ctx = f": {e.context}" if e.context else ""
            out.append(f"- {e.source_id} --{e.relation_type} ({e.weight:.2f})--> {e.target_id}{ctx}")
    out += ["", f"Graph confidence for this question: {bundle.graph_confidence:.2f} "
            f"(coverage of the question's terms {bundle.coverage:.0%})", "", "## Voice", VOICE]
    return "\n".join(out)

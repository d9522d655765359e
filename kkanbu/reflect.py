"""``kkanbu_reflect``: contradictions and tensions in a profile, strongest first.

* ``edge``: active ``contradicts`` / ``challenges`` edges (score = weight × min confidence of the ends).
* ``polarity``: two nodes saying much the same thing (stem Jaccard ≥ 0.35 over content) where one is
  negated and the other is not — stances that pull against each other with no edge recorded.
* ``confidence_vs_support``: a node held high (≥ 0.8) whose challengers outweigh its supporters, or
  a node held low (< 0.5) with at least two confident supporters.
"""

from __future__ import annotations


from .models import ReflectResult, Tension
from .text import jaccard, negated, stems
from .records import ProfileRecords


def reflect(profile: ProfileRecords) -> ReflectResult:
    g = profile.graph()
    nodes = {n.id: n for n in profile.nodes(status="active")}
    out: list[Tension] = []
    for u, v, d in g.edges(data=True):
        if d["relation_type"] in ("contradicts", "challenges"):
            out.append(Tension(kind="edge", node_ids=[u, v], relation_type=d["relation_type"],
                               score=round(d["weight"] * min(nodes[u].confidence, nodes[v].confidence), 4),
                               description=f"{u} {d['relation_type']} {v}: “{nodes[u].content[:90]}” vs "
                                           f"“{nodes[v].content[:90]}”"))
    linked = {frozenset((u, v)) for u, v in g.edges()}
    ids = sorted(nodes)
    st = {i: stems(nodes[i].content) for i in ids}
    neg = {i: negated(nodes[i].content) for i in ids}
    if len(ids) <= 3000:  # pairwise polarity check is O(n²); skipped on huge generated profiles
        for a_i, a in enumerate(ids):
            for b in ids[a_i + 1:]:
                if neg[a] != neg[b] and frozenset((a, b)) not in linked:
                    j = jaccard(st[a], st[b])
                    if j >= 0.35:
                        out.append(Tension(kind="polarity", node_ids=[a, b], score=round(j, 4),
                                           description=f"{a} and {b} share wording but one is negated: "
                                                       f"“{nodes[a].content[:90]}” / “{nodes[b].content[:90]}”"))
    for nid, n in nodes.items():
        sup = sum(d["weight"] * nodes[u].confidence for u, _, d in g.in_edges(nid, data=True)
                  if d["relation_type"] in ("supports", "exemplifies", "derives_from"))
        cha = sum(d["weight"] * nodes[u].confidence for u, _, d in g.in_edges(nid, data=True)
                  if d["relation_type"] in ("challenges", "contradicts"))
        if n.confidence >= 0.8 and cha > sup and cha > 0:
            out.append(Tension(kind="confidence_vs_support", node_ids=[nid], score=round(cha - sup, 4),
                               description=f"{nid} is held at {n.confidence:.2f} but its challengers "
                                           f"({cha:.2f}) outweigh its support ({sup:.2f})"))
        elif n.confidence < 0.5 and sup >= 1.2:
            out.append(Tension(kind="confidence_vs_support", node_ids=[nid], score=round(sup, 4),
                               description=f"{nid} is held at only {n.confidence:.2f} yet is supported "
                                           f"by confident nodes ({sup:.2f})"))
    out.sort(key=lambda t: (-t.score, t.kind, t.node_ids))
    return ReflectResult(profile=profile.name, tensions=out)

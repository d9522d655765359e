"""Retrieval: BM25 + expansion + BFS, paraphrased questions, context assembly, graph confidence."""

import networkx as nx
import pytest

from kkanbu.retrieval import bfs, render
from kkanbu.text import expand, query_terms, stem

# question phrased in other words than the nodes → stances that must come back among the direct
# matches (the node's own wording shares few or none of the question's words)
PARAPHRASES = [
    ("Should we fiddle with the knobs of the optimiser to squeeze out a few more points?",
     {"v-tuning-sceptic", "p-stop-tuning", "o-tuned-fragile"}),
    ("Is this run a fluke? How much should I trust one lucky run?",
     {"v-evidence-seeds", "p-distrust-small-gain", "p-three-seeds"}),
    ("The agent aces the layout it trained on but crashes in crowded forests — is it memorising?",
     {"r-single-density", "o-dense-collapse", "r-interpolation"}),
    ("A new module raised the number by 4%; can we call it progress without knowing what it does?",
     {"v-mechanism", "p-ask-why-score", "p-ablate"}),
    ("Would you rather do a few big costly studies or lots of small ones?",
     {"v-breadth", "p-cheap-first", "v-patience"}),
    ("Should the next experiment aim at the largest expected improvement?",
     {"v-next-gap"}),
]


@pytest.mark.parametrize("question, expected", PARAPHRASES)
def test_paraphrased_questions_retrieve_the_right_stances(example, question, expected):
    b = example.retrieve(question)
    direct = [n.id for n in b.nodes if n.direct]
    assert expected & set(direct[:5]), (direct, b.terms, b.expanded_terms)


def test_expansion_is_what_finds_them(example, monkeypatch):
    # without the related-term table the fiddle/knobs question misses every tuning stance
    import kkanbu.retrieval as R

    q = PARAPHRASES[0][0]
    monkeypatch.setattr(R, "expand", lambda terms: [])
    direct = [n.id for n in example.retrieve(q).nodes if n.direct]
    assert not PARAPHRASES[0][1] & set(direct[:3])


def test_query_terms_stems_and_table():
    assert query_terms("Should we tune the learning rate, or generalise?") == [
        "learning rate", "tune", "generalize"]
    assert stem("generalisation".replace("isation", "ization")) == stem("generalizing")
    assert stem("tuning") == stem("tuned") == stem("tune")
    assert "hyperparameter" in expand(["knobs"]) and "seed" in expand(["fluke"])
    assert expand(["zebra"]) == []


def test_bfs_score_decay_times_weight():
    g = nx.MultiDiGraph()
    g.add_edge("a", "b", key="e1", relation_type="supports", weight=0.8)
    g.add_edge("c", "b", key="e2", relation_type="refines", weight=1.0)
    g.add_edge("c", "d", key="e3", relation_type="supports", weight=0.5)
    got = bfs(g, {"a": 1.0}, depth=2, decay=0.5, cap=64)
    # b = 1.0 × 0.5 × 0.8 = 0.4 (depth 1); c = 0.4 × 0.5 × 1.0 = 0.2 (depth 2); d is depth 3
    assert got == {"a": (1.0, 0), "b": (0.4, 1), "c": (0.2, 2)}


def test_bundle_separates_direct_from_neighbours_identity_first(example):
    b = example.retrieve("Is a sweep of hyperparameters worth the seeds?")
    assert any(n.direct for n in b.nodes) and any(not n.direct for n in b.nodes)
    assert [n.direct for n in b.nodes] == sorted((n.direct for n in b.nodes), reverse=True)
    p = b.prompt
    assert p.index("## Direct matches") < p.index("## Neighbouring context") < p.index(
        "## Relationship map") < p.index("## Voice")
    direct_part = p[p.index("## Direct matches"):p.index("## Neighbouring context")]
    heads = [line[4:] for line in direct_part.splitlines() if line.startswith("### ")]
    order = ["value", "pattern", "preference", "reasoning", "observation"]
    assert heads == sorted(heads, key=lambda t: order.index(t) if t in order else 99)
    assert render(b) == p


def test_low_confidence_material_is_tagged(example):
    b = example.retrieve("Is it worth one slow expensive experiment for a central question?")
    low = [n for n in b.nodes if n.id == "v-patience"]
    assert low and low[0].low_confidence
    assert "[v-patience] (confidence 0.45) [low confidence]" in b.prompt


def test_graph_confidence(example):
    hit = example.retrieve("How many seeds before a claim is real?")
    miss = example.retrieve("What is the capital of France?")
    assert 0.5 < hit.graph_confidence <= 1.0
    assert miss.graph_confidence == 0.0 and miss.nodes == []


def test_retrieval_ignores_pending_and_superseded(example):
    example.correct("v-breadth", content="I prefer many cheap comparable trials, most of the time.")
    ids = {n.id for n in example.retrieve("many cheap comparable trials").nodes}
    assert "v-breadth" not in ids

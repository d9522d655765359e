"""The networkx view of one profile's active graph, cached per store and kept in step with writes.

Local writes update the cached graph in place; a write by another process bumps the profile's
``revision`` in the database, and the next read rebuilds the graph.
"""

from __future__ import annotations

import weakref

import networkx as nx

from .tables import ProfileStore

# Per store, per profile. Keyed weakly and holding no reference to the store, so a dropped store's
# graphs go with it.
_graphs: "weakref.WeakKeyDictionary[ProfileStore, dict[str, ProfileGraph]]" = weakref.WeakKeyDictionary()


class ProfileGraph:
    """Active nodes (attributes: node_type, confidence) and active edges between active nodes
    (attributes: id, relation_type, weight). A ``MultiDiGraph``: two nodes may share several edges."""

    def __init__(self, store: ProfileStore, profile: str) -> None:
        self.profile = profile
        self.g = nx.MultiDiGraph()
        self.revision = -1
        self.rebuild(store)

    def rebuild(self, store: ProfileStore) -> None:
        p = self.profile
        # The revision is read first: a write landing between the reads leaves it stale, and the
        # next fresh() rebuilds again (never the other way round).
        revision = store.revision(p)
        g = nx.MultiDiGraph()
        g.add_nodes_from((r[0], {"node_type": r[1], "confidence": r[2]}) for r in store.q(
            "SELECT id, node_type, confidence FROM nodes WHERE profile = ? AND status = 'active'",
            (p,)))
        g.add_edges_from(
            (r[1], r[2], r[0], {"relation_type": r[3], "weight": r[4]})
            for r in store.q(
                "SELECT id, source_id, target_id, relation_type, weight FROM edges "
                "WHERE profile = ? AND status = 'active'", (p,))
            if r[1] in g and r[2] in g)
        self.g, self.revision = g, revision

    def fresh(self, store: ProfileStore) -> nx.MultiDiGraph:
        """The graph, rebuilt first if another connection wrote the profile."""
        if store.revision(self.profile) != self.revision:
            self.rebuild(store)
        return self.g

    def apply(self, store: ProfileStore, ops: list[tuple], revision: int, previous: int) -> None:
        """Record a local write: ``ops`` (``("add_node", ...)``, ``("remove_node", id)``,
        ``("add_edge", ...)``) took the profile from revision ``previous`` to ``revision``; when
        the graph was not at ``previous`` (someone else wrote in between) it is rebuilt instead."""
        if previous != self.revision:
            self.rebuild(store)
            return
        for op, *args in ops:
            {"add_node": self.add_node, "remove_node": self.remove_node,
             "add_edge": self.add_edge}[op](*args)
        self.revision = revision

    def add_node(self, node_id: str, node_type: str, confidence: float) -> None:
        self.g.add_node(node_id, node_type=node_type, confidence=confidence)

    def remove_node(self, node_id: str) -> None:
        if node_id in self.g:
            self.g.remove_node(node_id)

    def add_edge(self, edge_id: str, src: str, dst: str, relation_type: str, weight: float) -> None:
        if src in self.g and dst in self.g:
            self.g.add_edge(src, dst, key=edge_id, relation_type=relation_type, weight=weight)


def graph_for(store: ProfileStore, profile: str) -> ProfileGraph:
    """The cached graph of ``profile`` in ``store`` (built on first use)."""
    graphs = _graphs.setdefault(store, {})
    pg = graphs.get(profile)
    if pg is None:
        pg = graphs[profile] = ProfileGraph(store, profile)
    return pg


def neighbours(g: nx.MultiDiGraph, node: str, cap: int) -> list[tuple[str, str, str, float]]:
    """(neighbour, edge id, relation, weight) over in- and out-edges, strongest first, capped."""
    out = [(v, k, d["relation_type"], d["weight"]) for _, v, k, d in g.out_edges(node, keys=True, data=True)]
    out += [(u, k, d["relation_type"], d["weight"]) for u, _, k, d in g.in_edges(node, keys=True, data=True)]
    out.sort(key=lambda t: (-t[3], t[0], t[1]))
    return out[:cap]

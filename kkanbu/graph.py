"""The networkx view of one profile's active graph, cached per store and kept in step with writes.

Local writes update the cached graph in place; a write by another process bumps the profile's
``revision`` in the database, and the next read rebuilds the graph.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import networkx as nx

if TYPE_CHECKING:
    from .store import KkanbuStore


class ProfileGraph:
    """Active nodes (attributes: node_type, confidence) and active edges between active nodes
    (attributes: id, relation_type, weight). A ``MultiDiGraph``: two nodes may share several edges."""

    def __init__(self, store: "KkanbuStore", profile: str) -> None:
        self.store, self.profile = store, profile
        self.g = nx.MultiDiGraph()
        self.revision = -1
        self.rebuild()

    def rebuild(self) -> None:
        g = nx.MultiDiGraph()
        s, p = self.store, self.profile
        with s._lock:
            self.revision = s.revision(p)
            g.add_nodes_from((r[0], {"node_type": r[1], "confidence": r[2]}) for r in s.conn.execute(
                "SELECT id, node_type, confidence FROM nodes WHERE profile = ? AND status = 'active'",
                (p,)))
            g.add_edges_from(
                (r[1], r[2], r[0], {"relation_type": r[3], "weight": r[4]})
                for r in s.conn.execute(
                    "SELECT id, source_id, target_id, relation_type, weight FROM edges "
                    "WHERE profile = ? AND status = 'active'", (p,))
                if r[1] in g and r[2] in g)
        self.g = g

    def fresh(self) -> nx.MultiDiGraph:
        """The graph, rebuilt first if another connection wrote the profile."""
        if self.store.revision(self.profile) != self.revision:
            self.rebuild()
        return self.g

    # local, incremental updates (called inside the write transaction, with the new revision)
    def add_node(self, node_id: str, node_type: str, confidence: float) -> None:
        self.g.add_node(node_id, node_type=node_type, confidence=confidence)

    def remove_node(self, node_id: str) -> None:
        if node_id in self.g:
            self.g.remove_node(node_id)

    def add_edge(self, edge_id: str, src: str, dst: str, relation_type: str, weight: float) -> None:
        if src in self.g and dst in self.g:
            self.g.add_edge(src, dst, key=edge_id, relation_type=relation_type, weight=weight)

    def synced(self, revision: int, expected_previous: int) -> None:
        """Record the revision a local write produced; rebuild if someone else wrote in between."""
        if expected_previous != self.revision:
            self.rebuild()
        else:
            self.revision = revision


def graph_for(store: "KkanbuStore", profile: str) -> ProfileGraph:
    pg = store._graphs.get(profile)
    if pg is None:
        pg = store._graphs[profile] = ProfileGraph(store, profile)
    return pg


def neighbours(g: nx.MultiDiGraph, node: str, cap: int) -> list[tuple[str, str, str, float]]:
    """(neighbour, edge id, relation, weight) over in- and out-edges, strongest first, capped."""
    out = [(v, k, d["relation_type"], d["weight"]) for _, v, k, d in g.out_edges(node, keys=True, data=True)]
    out += [(u, k, d["relation_type"], d["weight"]) for u, _, k, d in g.in_edges(node, keys=True, data=True)]
    out.sort(key=lambda t: (-t[3], t[0], t[1]))
    return out[:cap]

"""Two processes writing one profile of one file (WAL, busy timeout, BEGIN IMMEDIATE)."""

import subprocess
import sys
import os
import textwrap
from pathlib import Path

from kkanbu import KkanbuStore

ROOT = Path(__file__).resolve().parents[2]
WRITER = textwrap.dedent("""
    import sys
    from kkanbu import KkanbuStore
    s = KkanbuStore(sys.argv[1])
    p = s.of_who("ada")
    for i in range(int(sys.argv[3])):
        r = p.learn(f"stance {sys.argv[2]}-{i}", node_type="value", confidence=0.7)
        if i:
            p.link(r.nodes[0].id, prev, "supports")
        prev = r.nodes[0].id
    s.close()
""")


def test_two_processes_write_one_profile(tmp_path):
    path = tmp_path / "kkanbu.db"
    KkanbuStore(path).of_who("ada")
    n = 40
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(path), tag, str(n)],
                              cwd=str(tmp_path), env={**os.environ, "PYTHONPATH": str(ROOT)},
                              stderr=subprocess.PIPE)
             for tag in ("a", "b")]
    for p in procs:
        assert p.wait(timeout=60) == 0, p.stderr.read().decode()
    s = KkanbuStore(path)
    p = s.profile("ada")
    nodes, edges = p.nodes(), p.edges()
    assert len(nodes) == 2 * n and len({x.id for x in nodes}) == 2 * n
    assert len(edges) == 2 * (n - 1) and len({e.id for e in edges}) == 2 * (n - 1)
    assert {x.content for x in nodes} == {f"stance {t}-{i}" for t in "ab" for i in range(n)}
    assert p.info().revision == 4 * n - 2  # every write bumped the revision exactly once
    assert p.graph().number_of_nodes() == 2 * n and p.graph().number_of_edges() == 2 * (n - 1)

"""Several processes appending to the same cards of one file: nothing lost, nothing duplicated, chains verify."""

import subprocess
import sys
from collections import Counter

from cards import CardStore
from tests.cards.cards_helpers import ANCHOR, planning

WORKER = r"""
import sys
from cards import CardStore
path, wid, count, cards = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4].split(",")
with CardStore(path) as s:
    for i in range(count):
        s.append_note(cards[(wid + i) % len(cards)], {"kind": "build", "text": f"w{wid}-{i}"})
"""


def test_four_processes_fifty_events_each(tmp_path):
    path = tmp_path / "cards.db"
    with CardStore(path) as s:
        s.create_stream({"name": "ppo", "paradigm": "PPO", "anchor": {"profile": ANCHOR}})
        ids = []
        for b in (1, 2, 3):
            cid = s.create_card({"stream": "ppo", "batch": b, "title": f"c{b}"}).card_id
            s.write_planning(cid, **planning())
            s.freeze(cid)
            ids.append(cid)
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, str(path), str(w), "50", ",".join(ids)]) for w in range(4)]
    assert [p.wait(timeout=60) for p in procs] == [0, 0, 0, 0]
    with CardStore(path) as s:
        texts = Counter(n.text for cid in ids for n in s.get(cid).results.build_notes)
        assert len(texts) == 200 and set(texts.values()) == {1}
        assert texts.keys() == {f"w{w}-{i}" for w in range(4) for i in range(50)}
        report = s.verify()
        assert report.ok and report.events_checked == 3 * 5 + 200 + 2

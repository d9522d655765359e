"""Tampering with cards.db from outside the library: the sqlite3 shell, and a forger who recomputes hashes."""

import json
import shutil
import subprocess
import sys

import pytest

from cards import CardStore, JsonlAnchorLog
from cards.errors import TamperDetected
from tests.cards.cards_helpers import ANCHOR, FORGER, PREDICTION_EDIT, PROV, Clock, planning, seed_result, shell

pytestmark = pytest.mark.skipif(shutil.which("sqlite3") is None, reason="needs the sqlite3 shell (apt-get install sqlite3)")


@pytest.fixture
def lab(tmp_path):
    db, log = tmp_path / "cards.db", JsonlAnchorLog(tmp_path / "anchors.jsonl")
    with CardStore(db, clock=Clock(), anchor_sink=log) as s:
        s.create_stream({"name": "ppo", "paradigm": "PPO", "anchor": {"profile": ANCHOR}})
        s.create_card({"stream": "ppo", "batch": 1, "title": "raise entropy cost"})
        s.write_planning("ppo-b1", **planning())
        s.freeze("ppo-b1")
        s.record_results("ppo-b1", seed_result(0, [91, 82, 71, 62, 52, 42]), provenance=PROV)
        assert s.verify(anchors=log).ok
    return db, log


def test_triggers_refuse_update_and_delete_from_the_shell(lab):
    db, log = lab
    out = shell(db, PREDICTION_EDIT)
    assert out.returncode != 0 and "append-only: UPDATE refused" in out.stderr
    out = shell(db, "DELETE FROM events WHERE subject = 'ppo-b1';")
    assert out.returncode != 0 and "append-only: DELETE refused" in out.stderr
    with CardStore(db) as s:
        assert s.verify(anchors=log).ok


def test_drop_trigger_and_change_prediction_is_detected(lab):
    db, log = lab
    out = shell(db, "DROP TRIGGER events_no_update; " + PREDICTION_EDIT)
    assert out.returncode == 0, out.stderr
    with CardStore(db) as s:
        assert "at most 1 point" in s.get("ppo-b1").expectation.prediction  # the edit took
        report = s.verify()
        assert not report.ok
        kinds = {(p.subject, p.problem, p.event_n) for p in report.problems}
        assert ("(database)", "missing_trigger", None) in kinds
        assert ("ppo-b1", "hash_mismatch", 4) in kinds  # event 4 is the expectation part
        assert report.first_broken == {"ppo-b1": 4}
        with pytest.raises(TamperDetected, match="hash_mismatch|missing_trigger"):
            s.verify(strict=True)


def test_forger_who_recomputes_every_hash_is_caught_by_anchors(lab):
    db, log = lab
    subprocess.run([sys.executable, "-c", FORGER, str(db)], check=True, cwd=".")
    with CardStore(db) as s:
        assert s.get("ppo-b1").expectation.prediction == "Composite changes by at most 1 point."
        assert s.verify().ok  # a perfect forgery is invisible from inside cards.db alone ...
        report = s.verify(anchors=log)  # ... but not against the anchors kept outside it
        assert not report.ok
        assert [(p.problem, p.event_n) for p in report.problems] == [("anchor_mismatch", 5), ("anchor_mismatch", 6)]
        assert report.first_broken == {"ppo-b1": 5}


def test_deleting_a_card_wholesale_is_caught_by_anchors(lab):
    db, log = lab
    assert shell(db, "DROP TRIGGER events_no_delete; DELETE FROM events WHERE subject='ppo-b1'; "
                     "DELETE FROM cards WHERE card_id='ppo-b1';").returncode == 0
    with CardStore(db) as s:
        problems = s.verify(anchors=log).problems
        assert ("missing_trigger", None) in [(p.problem, p.event_n) for p in problems]
        assert {(p.subject, p.problem) for p in problems if p.subject == "ppo-b1"} == {("ppo-b1", "anchor_missing")}


def test_anchor_file_edits_break_its_line_chain(lab):
    db, log = lab
    lines = log.path.read_text().splitlines()
    obj = json.loads(lines[1])
    obj["record"]["event_hash"] = "0" * 64
    lines[1] = json.dumps(obj)
    log.path.write_text("\n".join(lines) + "\n")
    with CardStore(db) as s:
        kinds = [p.problem for p in s.verify(anchors=log).problems]
        assert "anchor_file_broken" in kinds and "anchor_mismatch" in kinds


def test_cache_edit_is_detected(lab):
    db, log = lab
    assert shell(db, "UPDATE cards SET stage='registered' WHERE card_id='ppo-b1';").returncode == 0
    with CardStore(db) as s:
        assert [p.problem for p in s.verify().problems] == ["cache_mismatch"]


def test_failing_anchor_sink_rolls_the_event_back(tmp_path):
    def broken(record):
        raise OSError("disk full")

    with CardStore(tmp_path / "c.db", anchor_sink=broken) as s:
        with pytest.raises(OSError):
            s.create_stream({"name": "ppo", "paradigm": "PPO", "anchor": {"profile": ANCHOR}})
        assert s.list_streams() == []
        assert s.conn.execute("SELECT COUNT(*) FROM events").fetchone()[0] == 0


@pytest.mark.parametrize("sql, column", [
    ("UPDATE cards SET composite_mean = 99.0 WHERE card_id = 'ppo-b1';", "composite_mean"),
    ("UPDATE cards SET axis = 'entropy_cost: 0.01 → 0.05' WHERE card_id = 'ppo-b1';", "axis"),
    ("UPDATE cards SET n_seeds = 3 WHERE card_id = 'ppo-b1';", "n_seeds"),
])
def test_cache_column_edit_is_detected(lab, sql, column):
    db, log = lab
    assert shell(db, sql).returncode == 0
    with CardStore(db) as s:
        problems = s.verify().problems
        assert [(p.problem, p.detail.split(" = ")[0]) for p in problems] == [("cache_mismatch", f"cached column {column}")]


def test_cached_verdict_edit_is_detected(lab):
    db, log = lab
    # One seed of three planned: inconclusive. The forged cache claims not_falsified against the same reference.
    assert shell(db, "UPDATE cards SET verdict = 'not_falsified' WHERE card_id = 'ppo-b1';").returncode == 0
    with CardStore(db) as s:
        assert [r.verdict for r in s.progression("ppo").rows] == ["not_falsified"]  # the cache is read ...
        problems = s.verify().problems  # ... and verify replays it
        assert [p.problem for p in problems] == ["cache_mismatch"] and "cached verdict 'not_falsified'" in problems[0].detail

"""canonical_json: the bytes every digest is taken over; NaN and Infinity refused."""

import hashlib
import math
from pathlib import Path

import pytest

from sqlstore import NotCanonical, canonical_json


def test_keys_sorted_compact_utf8_kept():
    value = {"b": [1, 2.5, None, True], "a": {"z": "é — ünïcode", "y": -0.0}, "": 10**20}
    assert canonical_json(value) == '{"":100000000000000000000,"a":{"y":-0.0,"z":"é — ünïcode"},"b":[1,2.5,null,true]}'


def test_a_card_event_body_hashes_as_before():
    # sha256 of the body bytes the card store hashed before sqlstore (cards.db's own canonical_json).
    body = {"subject": "ppo-b1", "n": 1, "kind": "card_created", "at": "2026-12-13T10:00:00.000000+00:00",
            "payload": {"header": {"title": "entropy → 0.03", "batch": 1}}}
    assert hashlib.sha256(canonical_json(body).encode()).hexdigest() == (
        "952c43d7b02e75c7917b7dd5dbca0b8059cf7f05f058da31655cbe5e0b9996f3")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_and_infinity_are_refused_where_they_sit(bad):
    with pytest.raises(NotCanonical, match=r"\$\.results\[1\]\.score is .*send null or a finite number"):
        canonical_json({"results": [{"score": 1.0}, {"score": bad}]})
    with pytest.raises(ValueError):  # NotCanonical is a ValueError, as json.dumps(allow_nan=False) raised
        canonical_json(bad)


@pytest.mark.parametrize("bad", [{1, 2}, Path("/tmp"), b"bytes", {1: "a", "b": 2}])
def test_values_json_cannot_hold_are_refused(bad):
    with pytest.raises(NotCanonical):
        canonical_json({"x": bad})
    with pytest.raises(TypeError):
        canonical_json({"x": bad})


def test_the_audit_log_still_records_a_call_whose_arguments_json_cannot_hold(tmp_path):
    # A lenient client can send NaN (the MCP SDK's parser accepts it); the call is logged all the same.
    from servers.audit import AuditLog

    log = AuditLog(tmp_path / "a.db")
    log.record(server="kkanbu", role="analyst", arm="a", tool="kkanbu_learn", arguments={"metadata": {"x": math.nan}},
               outcome="error", duration_ms=1.0)
    (row,) = log.query()
    assert "$.metadata.x is nan" in row.args and "'x': nan" in row.args
    assert row.args_digest == hashlib.sha256(row.args.encode()).hexdigest()

"""The scripted brainstormer takes kkanbu's ranking of its candidate axes (fast: library + real SQLite)."""

from __future__ import annotations

from kkanbu import KkanbuStore, load_example
from servers.loop import AXES, axis_option, pick_axis


def test_brainstormer_takes_the_top_ranked_axis_not_the_first_listed(tmp_path):
    store = KkanbuStore(str(tmp_path / "kkanbu.db"))
    load_example(store)
    candidates = AXES["pil-control"]
    assert candidates[0][0] == "trainer.learning_rate"  # the old default: first of the list
    advice = store.profile("example").answer(
        "Which single change is most worth testing next?",
        options=[axis_option(a) for a in candidates]).model_dump()
    ranked = {r["option"]: r for r in advice["ranked_options"]}
    assert ranked[axis_option(candidates[0])]["score"] < 0  # the profile distrusts learning-rate tuning
    axis = pick_axis(candidates, advice)
    assert axis != candidates[0] and ranked[axis_option(axis)]["score"] >= 0
    store.close()


def test_without_a_ranking_the_first_candidate_is_taken():
    candidates = AXES["pil-control"]
    assert pick_axis(candidates, None) == candidates[0]
    supported = {"ranked_options": [
        {"option": axis_option(candidates[2]), "score": 0.4, "abstained": False},
        {"option": axis_option(candidates[1]), "score": 0.0, "abstained": True},
        {"option": axis_option(candidates[0]), "score": -0.5, "abstained": False}]}
    assert pick_axis(candidates, supported) == candidates[2]

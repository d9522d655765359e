import datetime as dt

import pytest

from kkanbu import KkanbuStore, load_example


class Clock:
    """A frozen clock that advances 1 ms per reading; ``advance(s)`` jumps forward."""

    def __init__(self) -> None:
        self.t = dt.datetime(2026, 3, 1, 12, 0, tzinfo=dt.timezone.utc)

    def __call__(self) -> str:
        self.t += dt.timedelta(milliseconds=1)
        return self.t.isoformat(timespec="microseconds")

    def advance(self, seconds: float) -> None:
        self.t += dt.timedelta(seconds=seconds)


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def store(clock, monkeypatch):
    monkeypatch.delenv("KKANBU_LLM_URL", raising=False)
    s = KkanbuStore(":memory:", clock=clock)
    yield s
    s.close()


@pytest.fixture
def example(store):
    load_example(store)
    return store.profile("example")


def _state_of(profile):
    """Everything a refused call must leave unchanged."""
    return (profile.export(), profile.store.revision(profile.name),
            sorted(profile.graph().nodes), sorted(profile.graph().edges(keys=True)))


@pytest.fixture
def state_of():
    return _state_of

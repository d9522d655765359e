"""Example plugins loaded as a job process loads them, and forgotten afterwards (the registries are global)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from navlab.lab import components

EXAMPLES = Path(components.__file__).parent / "examples" / "plugins"


def _sim_tables() -> list[dict]:
    """Every per-process plugin table navlab.sim holds (filled by navlab.lab.trainers.install_plugins)."""
    from navlab.sim import auxiliary, datasets, expert, nets
    from navlab.sim.train import ppo

    return [nets.PLUGIN_ENCODERS, nets.PLUGIN_HEADS, nets.PLUGIN_TRACKER_HEADS, ppo.PLUGIN_REWARD_TERMS,
            ppo.PLUGIN_CRITIC_FEATURES, auxiliary.PLUGIN_AUXILIARY, expert.PLUGIN_EXPERT_LAYERS,
            datasets.PLUGIN_DATA_TRANSFORMS]


@contextmanager
def examples_loaded(*names: str) -> Iterator[None]:
    """Load the named example plugins (all of them without names); restore the registry and empty
    navlab.sim's plugin tables afterwards."""
    before = dict(components._REGISTRY)
    paths = [EXAMPLES / name for name in names] if names else sorted(EXAMPLES.glob("*.py"))
    try:
        for path in paths:
            components.load_file(path, f"nodrift_plugins.examples.{path.stem}", f"plugin examples/{path.name}",
                                 f"plugin {path.name}")
        yield
    finally:
        components._REGISTRY.clear()
        components._REGISTRY.update(before)
        for table in _sim_tables():
            table.clear()

"""Building a plugin from navlab.sim's per-process tables (filled by navlab.lab.trainers.install_plugins)."""

from __future__ import annotations

from typing import Callable, Mapping

from navlab.sim.errors import ConfigError, NavlabError


def instantiate(table: Mapping[str, Callable], kind: str, name: str, params: Mapping[str, float], returns: str,
                error: type[NavlabError] = ConfigError) -> Callable:
    """``table[name](**params)`` for a plugin of ``kind`` (e.g. 'expert_layer'), which must return a
    callable (``returns`` says which), with errors that say what to do."""
    label = kind.replace("_", " ")
    if name not in table:
        raise error(f"{label} {name!r} is not registered in this process (registered: "
                    f"{', '.join(sorted(table)) or 'none'}); register it with @register({kind!r}, {name!r}) in a "
                    "plugins/*.py file of the card's workspace")
    try:
        made = table[name](**dict(params))
    except TypeError as exc:
        raise error(f"{label} {name!r}: its factory refused params {dict(params)}: {exc}; give the keyword "
                    "arguments it takes (see its register(..., params=...))") from None
    if not callable(made):
        raise error(f"{label} {name!r}: its factory must return {returns}, got {type(made).__name__}")
    return made

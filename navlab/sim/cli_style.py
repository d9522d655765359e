"""The one help style of every command line in the project: `nodrift` and navlab's own entry points
(``python -m navlab.lab.jobs.worker``, ``navlab.lab.jobs.runner``, ``navlab.sim.locomotion.train`` /
``report``).

``ArgumentParser`` is argparse's with :class:`HelpFormatter`; its sub-parsers inherit it. The
formatter appends ``(default: X)`` to an option's help where the default is a value a person can
pass back (not None, not a flag's False, not ""); help that already says ``default:`` (a default
computed at run time, such as ``$NODRIFT_LAB or ./lab``) is left as written. Standard library only,
so any layer (and a bare GPU machine) can use it.
"""

from __future__ import annotations

import argparse


def shown_default(action: argparse.Action) -> str | None:
    """The default as `--help` prints it, or None where there is no value worth printing."""
    value = action.default
    if action.required or value is None or value is argparse.SUPPRESS or isinstance(value, bool) or value == "":
        return None
    if isinstance(value, float):
        return f"{value:g}".replace("e+0", "e").replace("e+", "e")  # 2e8, not 200000000.0 or 2e+08
    return str(value)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's layout, a wider option column, and every real default shown."""

    def __init__(self, prog: str, max_help_position: int = 30, width: int | None = None) -> None:
        super().__init__(prog, max_help_position=max_help_position, width=width)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = shown_default(action)
        if default is None or "default:" in text or "%(default)" in text:
            return text
        return f"{text} (default: {default.replace('%', '%%')})"


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser in the project's help style (sub-parsers are built with the same class)."""

    def __init__(self, *args, formatter_class: type[argparse.HelpFormatter] = HelpFormatter, **kwargs) -> None:
        super().__init__(*args, formatter_class=formatter_class, **kwargs)

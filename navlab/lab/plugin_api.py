"""The agent-facing plugin API: one Markdown document, served as the MCP resource navlab://plugin-api.

The text lives in plugin_api.md; the worked examples are the shipped (and tested) files of
examples/plugins, appended verbatim so the document never drifts from code that runs. Imports no JAX.
"""

from __future__ import annotations

from pathlib import Path

from navlab.sim.expert_quantities import EXPERT_QUANTITIES
from navlab.sim.step_quantities import CRITIC_QUANTITIES, STEP_QUANTITIES

HERE = Path(__file__).parent
EXAMPLES = HERE / "examples" / "plugins"


def document() -> str:
    """The plugin API as Markdown, with every shipped example file."""
    text = (HERE / "plugin_api.md").read_text(encoding="utf-8")
    for name, quantities in (("STEP_QUANTITIES_TABLE", STEP_QUANTITIES), ("CRITIC_QUANTITIES_TABLE", CRITIC_QUANTITIES),
                             ("EXPERT_QUANTITIES_TABLE", EXPERT_QUANTITIES)):
        text = text.replace(name, _table(quantities))
    for path in sorted(EXAMPLES.glob("*.py")):
        text += f"\n### {path.name}\n\n```python\n{path.read_text(encoding='utf-8').rstrip()}\n```\n"
    return text


def _table(quantities: dict[str, str]) -> str:
    """Markdown rows of a {key: "[shape] meaning"} dict."""
    return "\n".join(f"| `{k}` | {v.split('] ', 1)[0]}] | {v.split('] ', 1)[1]} |" for k, v in quantities.items())

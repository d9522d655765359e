"""The component registry: named building blocks a workspace configuration can refer to.

Kinds: ``encoder``, ``action_head``, ``tracker_head``, ``auxiliary``, ``reward_term``, ``critic_feature``,
``expert_layer``, ``data_transform``, ``filter``, ``diagnostic`` (navlab://plugin-api documents each). navlab registers
its built-ins; a workspace plugin (``plugins/*.py``) adds its own with the same call::

    from navlab.lab.components import register

    @register("diagnostic", "turn-rate", params={"window": "steps averaged (int)"})
    def turn_rate(subject, window=10): ...   # -> dict; see navlab.lab.diagnostics for `subject`

Plugins may add modules around the core network, change the demonstrations, shape PPO's reward and
critic, filter the policy at test time and analyse; they may not touch the environment or the
evaluation: they run only in the sandbox (navlab.lab.sandbox), a plugin card is evaluated from an
exported policy without its code (navlab.lab.policy_export), and the envelope runs each plugin on
abstract inputs of its kind (navlab.lab.plugin_check).
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel

from navlab.sim.errors import NavlabError
from navlab.sim.filter_configs import FILTER_CONFIGS, describe, summary

KINDS = ("encoder", "action_head", "tracker_head", "auxiliary", "reward_term", "critic_feature", "expert_layer",
         "data_transform", "filter", "diagnostic")
#: The reward terms of appendix B that the environment computes itself (scales go in `reward`).
BUILTIN_REWARD_TERMS = ("goal", "progress", "collision", "fall", "smoothness", "backward", "time_to_collision",
                        "stuck", "waypoint_progress")


class ComponentError(NavlabError):
    """An unknown component or kind, or a plugin that cannot be loaded."""


@dataclass(frozen=True)
class Component:
    kind: str
    name: str
    factory: Callable
    params: dict[str, str] = field(default_factory=dict)
    description: str = ""
    source: str = "navlab"


class ComponentInfo(BaseModel):
    kind: str
    name: str
    params: dict[str, str]
    description: str
    source: str


_REGISTRY: dict[tuple[str, str], Component] = {}
_loading_source: list[str] = []


def register(kind: str, name: str, *, params: dict[str, str] | None = None, description: str = ""):
    """Decorator: register `factory` as component `name` of `kind`."""
    if kind not in KINDS:
        raise ComponentError(f"unknown component kind {kind!r}; kinds are {', '.join(KINDS)}")

    def decorator(factory: Callable) -> Callable:
        source = _loading_source[-1] if _loading_source else "navlab"
        doc = description or (factory.__doc__ or "").strip().split("\n")[0]
        _REGISTRY[(kind, name)] = Component(kind, name, factory, dict(params or {}), doc, source)
        return factory

    return decorator


def get(kind: str, name: str) -> Component:
    if (kind, name) not in _REGISTRY:
        names = sorted(n for k, n in _REGISTRY if k == kind)
        raise ComponentError(f"unknown {kind} {name!r}; registered: {', '.join(names) or 'none'}")
    return _REGISTRY[(kind, name)]


def known(kind: str, name: str) -> bool:
    return (kind, name) in _REGISTRY


def listing(kind: str | None = None) -> list[ComponentInfo]:
    return [ComponentInfo(kind=c.kind, name=c.name, params=c.params, description=c.description, source=c.source)
            for (k, _), c in sorted(_REGISTRY.items()) if kind in (None, k)]


def declared(workspace: Path) -> set[tuple[str, str]]:
    """(kind, name) pairs a workspace's plugins register, read statically (nothing is imported)."""
    found = set()
    for path in sorted((workspace / "plugins").glob("*.py")):
        found |= declared_in(path)
    return found


def _register_calls(path: Path) -> list:
    """The ``register(kind, name, ...)`` calls with constant kind and name in one plugin file (its AST)."""
    import ast

    try:
        tree = ast.parse(Path(path).read_text(encoding="utf-8"))
    except (SyntaxError, UnicodeDecodeError):
        return []
    return [node for node in ast.walk(tree)
            if isinstance(node, ast.Call) and ast.unparse(node.func).split(".")[-1] == "register"
            and len(node.args) >= 2 and all(isinstance(a, ast.Constant) for a in node.args[:2])]


def declared_in(path: Path) -> set[tuple[str, str]]:
    """(kind, name) pairs one plugin file registers with constant arguments, read statically."""
    return {(node.args[0].value, node.args[1].value) for node in _register_calls(path)}


def declared_params(workspace: Path, kind: str) -> dict[str, set[str]]:
    """{name: parameter names} of the `kind` components a workspace's plugins register with a constant
    ``params={...}`` table (read statically; a name registered without one has no parameters)."""
    import ast

    found: dict[str, set[str]] = {}
    for path in sorted((workspace / "plugins").glob("*.py")):
        for node in _register_calls(path):
            if node.args[0].value == kind:
                table = next((k.value for k in node.keywords if k.arg == "params"), None)
                keys = table.keys if isinstance(table, ast.Dict) else []
                found[node.args[1].value] = {k.value for k in keys if isinstance(k, ast.Constant)}
    return found


def check_filter_params(config, workspace: Path | None) -> None:
    """A plugin filter's params are names it registered (built-ins are checked by their config, FilterSpec)."""
    plugin = declared_params(workspace, "filter") if workspace is not None else {}
    for spec in config.filters:
        if spec.name in FILTER_CONFIGS:
            continue
        valid = plugin[spec.name] if spec.name in plugin else set(get("filter", spec.name).params) \
            if known("filter", spec.name) else None
        unknown = sorted(set(spec.params) - valid) if valid is not None else []
        if unknown:
            raise ComponentError(f"filter {spec.name!r} has no parameters {unknown}; it registered "
                                 f"{sorted(valid) or 'none'} (its register(..., params={{...}}) table)")


def check_names(config, workspace: Path | None) -> None:
    """Every component a configuration names is built in or declared by the workspace's plugins."""
    plugin = declared(workspace) if workspace is not None else set()
    wanted = [("encoder", config.network.encoder), ("action_head", config.network.head)]
    wanted += [("filter", f.name) for f in config.filters]
    wanted += [("tracker_head", config.network.tracker_head)] if config.network.tracker_head else []
    wanted += [("auxiliary", a.name) for a in config.network.auxiliary]
    wanted += [("critic_feature", c.name) for c in config.critic_features]
    wanted += [("expert_layer", e.name) for e in config.dataset.expert_layers]
    wanted += [("data_transform", t.name) for t in config.dataset.transforms]
    wanted += [("reward_term", name) for name in config.reward if name not in BUILTIN_REWARD_TERMS]
    for kind, name in wanted:
        if not known(kind, name) and (kind, name) not in plugin:
            names = sorted({n for k, n in _REGISTRY if k == kind} | {n for k, n in plugin if k == kind})
            raise ComponentError(f"unknown {kind} {name!r}; registered: {', '.join(names) or 'none'} "
                                 "(a plugin in plugins/ may register more)")
    check_filter_params(config, workspace)


def load_plugins(workspace: Path, label: str) -> list[str]:
    """Import every ``plugins/*.py`` of a workspace; a plugin that raises is a clear error."""
    loaded = []
    for path in sorted((workspace / "plugins").glob("*.py")):
        load_file(path, f"nodrift_plugins.{label}.{path.stem}", f"plugin {label}/{path.name}",
                  f"plugin {path.name} of workspace {label!r}")
        loaded.append(path.name)
    return loaded


def load_file(path: Path, module_name: str, source: str, what: str) -> None:
    """Import one plugin file; what it registers is marked with `source`; an import error is clear."""
    module_name = module_name.replace("-", "_")
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    _loading_source.append(source)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise ComponentError(f"{what} raised at import: {type(exc).__name__}: {exc}; fix the file and try "
                             "again") from None
    finally:
        _loading_source.pop()
    sys.modules[module_name] = module


# Built-ins that the trainers implement; registered here so configurations can name them.
register("encoder", "mlp", description="the observation fed straight to the core MLP")(lambda: "mlp")
register("encoder", "attention", params={"heads": "attention heads (4)", "embed": "token width (64)"},
         description="beams as tokens with a learned per-token gate, pooled")(lambda: "lidar-attention")
register("action_head", "command", description="tanh-rescaled command")(lambda: "command")
register("action_head", "categorical", params={"bins": "bins per command axis"},
         description="a categorical distribution per command axis")(lambda: "categorical")
# Filters come from navlab.sim.filter_configs: one name and one parameter list (its config's fields).
for _name, _cls in FILTER_CONFIGS.items():
    register("filter", _name, params=describe(_cls), description=summary(_cls))(lambda _name=_name: _name)

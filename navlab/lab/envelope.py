"""The fair-comparison envelope (docs/architecture.md §8): what every experiment keeps fixed.

`check(...)` verifies each pinned item and says, for each, pass or fail and why. Plugins are read
statically: they may add modules around the core network, never import or patch the simulation
or the evaluation (evaluation also runs in a process that never imports a workspace's plugins).
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

from pydantic import BaseModel

from navlab.lab import components
from navlab.lab.workspace import WITH_DATASET, ExperimentConfig

CORE_MLP = [512, 256, 128]
TRAIN_DENSITY = 0.04
FROZEN_BODIES = ("kinematic", "go1")
SIMULATION_MODULES = ("navlab.sim.env", "navlab.sim.forest", "navlab.sim.lidar", "navlab.sim.bodies", "navlab.sim.planner",
                      "navlab.sim.evaluation", "navlab.sim.config", "navlab.sim.expert", "mujoco")
SEED_PROTOCOL = 3


class Check(BaseModel):
    name: str
    passed: bool
    why: str


class EnvelopeReport(BaseModel):
    passed: bool
    checks: list[Check]

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]


def _plugin_problems(path: Path) -> list[str]:
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=path.name)
    except (SyntaxError, UnicodeDecodeError) as exc:
        return [f"{path.name} does not parse: {exc}"]
    problems = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            if any(name == m or name.startswith(m + ".") for m in SIMULATION_MODULES):
                problems.append(f"{path.name} line {node.lineno} imports {name} (the simulation / evaluation is pinned)")
        if isinstance(node, (ast.Assign, ast.AugAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                text = ast.unparse(target)
                if text.startswith(("navlab.", "sys.modules")):
                    problems.append(f"{path.name} line {node.lineno} assigns to {text} (no patching of navlab)")
        if isinstance(node, ast.Call) and ast.unparse(node.func) in ("setattr", "__import__", "importlib.import_module"):
            problems.append(f"{path.name} line {node.lineno} calls {ast.unparse(node.func)} (dynamic patching or "
                            "imports are not checkable; use plain imports)")
    return problems


def check(config: ExperimentConfig, *, workspace: Path | None, anchor: ExperimentConfig, eval_hash: str,
          pinned_eval_hash: str | None) -> EnvelopeReport:
    """Every pinned item, pass or fail with the reason."""
    checks: list[Check] = []

    def add(name: str, passed: bool, ok: str, bad: str) -> None:
        checks.append(Check(name=name, passed=passed, why=ok if passed else bad))

    perception = {k: v for k, v in config.env.items() if k in ("n_beams", "lidar_range")}
    # A plugin encoder reads the same 75-value observation (the jailed shape check below runs it on one).
    plugin = components.declared(workspace) if workspace is not None else set()
    encoder_known = components.known("encoder", config.network.encoder) or ("encoder", config.network.encoder) in plugin
    add("lidar_only_perception", not perception and encoder_known,
        f"64-beam LiDAR is the only perception; encoder {config.network.encoder!r} reads the observation",
        f"perception changed ({perception}) or unknown encoder {config.network.encoder!r}")
    add("frozen_body", config.body in FROZEN_BODIES and not any("body" in k for k in config.trainer),
        f"body {config.body!r} is a frozen locomotion layer",
        f"body {config.body!r} is not one of {FROZEN_BODIES}, or the trainer changes it")
    add("physics_arena_obstacles", not config.env,
        "no environment field is overridden",
        f"environment fields are pinned, but the configuration overrides {sorted(config.env)}; remove them")
    curriculum = sorted(k for k in config.trainer if "density" in k or "curriculum" in k)
    add("training_density", math.isclose(config.dataset.density, TRAIN_DENSITY) and not curriculum,
        "training density 0.04 for the whole run",
        f"training density must stay {TRAIN_DENSITY} with no curriculum (dataset.density "
        f"{config.dataset.density}, trainer keys {curriculum})")
    same = pinned_eval_hash is None or eval_hash == pinned_eval_hash
    add("evaluation_byte_identical", same,
        f"evaluation code and configuration hash {eval_hash[:16]}… matches the lab's pin",
        f"evaluation hash {eval_hash[:16]}… differs from the lab's pinned {str(pinned_eval_hash)[:16]}…: the "
        "evaluation sweep or simulation code changed")
    add("core_mlp", config.network.hidden == CORE_MLP,
        "core MLP (512, 256, 128)", f"core MLP must be {CORE_MLP}, got {config.network.hidden}")
    ratio = config.dataset.transitions / max(anchor.dataset.transitions, 1)
    add("dataset_order_of_magnitude", config.paradigm not in WITH_DATASET or 10 ** -0.5 <= ratio <= 10 ** 0.5,
        f"{config.dataset.transitions} transitions, {ratio:.2f}x the anchor's",
        f"{config.dataset.transitions} transitions is {ratio:.2f}x the anchor's {anchor.dataset.transitions}; keep "
        "within a factor of ~3.2 (the same order of magnitude)")
    add("seed_protocol", len(set(config.seeds)) == SEED_PROTOCOL,
        f"three seeds {config.seeds}, staged (one first, two more unless it craters)",
        f"the protocol is three distinct seeds, got {config.seeds}")
    problems = []
    if workspace is not None:
        for path in sorted((workspace / "plugins").glob("*.py")):
            problems += _plugin_problems(path)
    add("plugins", not problems, "plugins import nothing of the simulation or evaluation", "; ".join(problems))
    return EnvelopeReport(passed=all(c.passed for c in checks), checks=checks)

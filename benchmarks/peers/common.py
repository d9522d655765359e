"""What the peer benchmarks share (``brax_ppo.py`` on NavEnv, ``brax_locomotion.py`` on the Go1 joystick):
the timing method, Brax's trainer timed by its own epochs, and the JSON result file.

Timing: a trainer runs its budget in equal parts; env-steps/s (rollouts AND updates) counts the parts after
the warm-up ones, compile_s is the whole call's wall (train_s, set-up included) beyond its steps at that
rate (:func:`rates`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable


def rates(parts: list[tuple[int, float]], total_s: float, warm: int) -> dict:
    """parts [(env steps, wall s)] in order -> steady env-steps/s (the parts after the first ``warm``) and
    compile_s: the whole call's wall beyond its steps at that rate."""
    rest = parts[warm:]
    sps = sum(s for s, _ in rest) / sum(t for _, t in rest)
    steps = sum(s for s, _ in parts)
    return {"env_steps": steps, "env_steps_per_s": sps, "compile_s": max(total_s - steps / sps, 0.0),
            "train_s": total_s, "parts": [{"env_steps": s, "wall_s": t} for s, t in parts]}


def timed_brax_train(train: Callable[..., tuple], warm: int, **kwargs: Any) -> tuple[dict, Callable, Any]:
    """Call Brax's ``train`` (``brax.training.agents.ppo.train.train``) with ``kwargs`` and a progress_fn that
    records each epoch's env steps and wall (``training/walltime``: its own clock, evaluations off);
    returns (:func:`rates` record with ``warm`` warm-up epochs, make_policy, params)."""
    parts: list[tuple[int, float]] = []
    walls = [0.0]

    def progress(step: int, metrics: dict) -> None:
        wall = float(metrics["training/walltime"])
        parts.append((step - sum(s for s, _ in parts), wall - walls[-1]))
        walls.append(wall)

    t = time.time()
    make_policy, params, _ = train(progress_fn=progress, run_evals=False, **kwargs)
    return rates(parts, time.time() - t, warm=warm), make_policy, params


def write_result(record: dict, out: str | Path, name: str, scale: str, tag: str = "") -> Path:
    """``out/<name>_<scale>[_<tag>]_<platform>.json`` (platform: ``record["machine"]["platform"]``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}_{scale}{'_' + tag if tag else ''}_{record['machine']['platform']}.json"
    path.write_text(json.dumps(record, indent=1, default=str))
    print(f"wrote {path}")
    return path

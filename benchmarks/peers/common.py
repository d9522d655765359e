"""What the peer benchmarks share (``brax_ppo.py`` on NavEnv, ``brax_locomotion.py`` on the Go1 joystick):
the timing method, Brax's trainer timed by its own epochs, the jax shim Brax needs, and the JSON result file.

Timing: a trainer runs its budget in equal parts; env-steps/s (rollouts AND updates) counts the parts after
the warm-up ones, compile_s is the whole call's wall (train_s, set-up included) beyond its steps at that
rate (:func:`rates`).
"""

from __future__ import annotations

import argparse
import json
import os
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


def install_jax_shims() -> None:
    """Brax 0.14.2's trainers call ``jax.device_put_replicated``, which our pinned jax (0.10+) has turned
    into an AttributeError (deprecated since 0.8); jax still ships the function under ``jax._src.api``,
    so it is put back for this process only (benchmarks, never navlab or the servers)."""
    import jax

    if "device_put_replicated" not in vars(jax):
        from jax._src import api

        jax.device_put_replicated = api.device_put_replicated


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


def peer_parser(doc: str, scales: dict) -> argparse.ArgumentParser:
    """The options every peer benchmark has: --scale, --steps, --envs, --arms, --tag, --out (a script adds
    its own, then reads the arms with :func:`parse_arms`)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--scale", choices=sorted(scales), default="small")
    ap.add_argument("--steps", type=int, default=None, help="env-step budget of each arm (default: the scale's)")
    ap.add_argument("--envs", type=int, default=None)
    ap.add_argument("--arms", default="ours,brax")
    ap.add_argument("--tag", default="")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "results"))
    return ap


def parse_arms(ap: argparse.ArgumentParser, argv=None) -> tuple[argparse.Namespace, list[str]]:
    """(args, arms): --arms as a list of "ours" / "brax", refusing any other name."""
    args = ap.parse_args(argv)
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    if not arms or set(arms) - {"ours", "brax"}:
        ap.error(f"--arms {args.arms!r}: name one or both of ours, brax (comma-separated)")
    return args, arms


def finish_record(record: dict) -> dict:
    """Add the throughput ratio ours / Brax (where both arms ran), the load after and the machine."""
    from benchmarks.machine import machine

    a = record["arms"]
    if "ours" in a and "brax" in a:
        record["throughput_ratio_ours_over_brax"] = a["ours"]["env_steps_per_s"] / a["brax"]["env_steps_per_s"]
    record["uptime_after"] = os.getloadavg()
    record["machine"] = machine()
    return record


def write_result(record: dict, out: str | Path, name: str, scale: str, tag: str = "") -> Path:
    """``out/<name>_<scale>[_<tag>]_<platform>.json`` (platform: ``record["machine"]["platform"]``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}_{scale}{'_' + tag if tag else ''}_{record['machine']['platform']}.json"
    path.write_text(json.dumps(record, indent=1, default=str))
    print(f"wrote {path}")
    return path

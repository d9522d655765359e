"""benchmarks/train_flops.py: the FLOP count multiplies scan bodies by their length (XLA's own count does
not), and a tiny CPU run writes a JSON row per trainer × precision with a positive count and time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from benchmarks.train_flops import jaxpr_flops, xla_cost

ROOT = Path(__file__).resolve().parents[3]


def test_scan_of_matmuls_counts_every_step():
    def chain(x, w):
        return jax.lax.scan(lambda c, _: (jnp.tanh(c @ w), None), x, None, length=7)[0]

    x, w = jnp.ones((16, 32)), jnp.ones((32, 32))
    counted = jaxpr_flops(jax.make_jaxpr(chain)(x, w).jaxpr)
    assert counted["matmul"] == 7 * 2 * 16 * 32 * 32
    assert counted["other"] == 7 * 16 * 32  # one tanh per element per step
    assert counted["while_loops"] == 0
    assert xla_cost(jax.jit(chain).lower(x, w).compile())["flops"] > 0


def _run(tmp_path: Path, *args: str) -> dict:
    out = tmp_path / "flops.json"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "train_flops.py"), "--scale", "tiny",
                           "--calls", "1", "--out", str(out), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


def _check_rows(record: dict, trainers: list[str], precisions: list[str]) -> None:
    rows = record["rows"]
    assert [(r["trainer"], r["precision"]) for r in rows] == [(t, p) for t in trainers for p in precisions]
    for r in rows:
        assert r["flops"] > 0 and r["matmul_flops"] > 0 and r["xla_flops"] > 0
        assert r["wall_s"] > 0 and r["flop_per_s"] == pytest.approx(r["flops"] / r["wall_s"])
        assert r["loss_finite"]
    assert record["machine"]["platform"] == "cpu" and record["peaks_tflops_dense"] is None


@pytest.mark.slow
def test_tiny_bc_run_writes_a_row_with_flops_and_time(tmp_path):
    record = _run(tmp_path, "--only", "bc", "--precision", "default")
    _check_rows(record, ["bc"], ["default"])
    bc = record["rows"][0]
    # 5 updates of batch 512 through 75-512-256-128-3, forward + backward ≈ 3 × forward
    forward = 2 * 512 * (75 * 512 + 512 * 256 + 256 * 128 + 128 * 3)
    assert 5 * 2.5 * forward < bc["matmul_flops"] < 5 * 3.5 * forward


@pytest.mark.slow
def test_tiny_iql_and_ppo_runs_write_a_row_per_precision(tmp_path):
    precisions = ["default", "bfloat16"]
    _check_rows(_run(tmp_path, "--only", "iql,ppo", "--precision", ",".join(precisions)), ["iql", "ppo"], precisions)


def test_unknown_precision_is_refused_with_the_choices(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "train_flops.py"), "--precision", "fp8"],
                          cwd=ROOT, env={**os.environ, "JAX_PLATFORMS": "cpu"}, capture_output=True, text=True)
    assert proc.returncode != 0 and "tensorfloat32" in proc.stderr

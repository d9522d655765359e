"""The navlab server process never imports JAX: the envelope check and review hash the evaluation
from file bytes, and training runs in workers (a server that imported JAX would take seconds to
start and hundreds of MB per role)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from navlab.lab.processes import child_env


def test_filters_envelope_review_and_launch_leave_jax_out_of_the_server_process(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tests.servers.jax_free_probe", str(tmp_path / "lab")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path, env=child_env())
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["after_import"] == [] and report["after_review_and_launch"] == [], report
    assert report["envelope_passed"] and report["eval_hash_check"], report
    assert report["jobs"] == ["generate-data", "train", "evaluate"]
    assert report["filter_refused"] and report["filters_set"], report


HASH = "import sys; from navlab.sim.sweep import EvalConfig, eval_hash; print(eval_hash(EvalConfig(body=sys.argv[1])))"


def _hash_of_tree(root, body="kinematic"):
    done = subprocess.run([sys.executable, "-c", HASH, body], capture_output=True, text=True, timeout=120, cwd=root,
                          env={**child_env(), "PYTHONPATH": str(root)})
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip()


def test_the_evaluation_hash_follows_the_bytes_of_the_simulation_it_runs(tmp_path):
    import shutil

    import navlab

    src = Path(navlab.__file__).parent
    tree = tmp_path / "tree"
    shutil.copytree(src, tree / "navlab", ignore=shutil.ignore_patterns("__pycache__", "*.npz", "*.png"))
    base = _hash_of_tree(tree)
    assert len(base) == 64 and base == _hash_of_tree(tree)
    (tree / "navlab/sim/nets.py").write_text((tree / "navlab/sim/nets.py").read_text() + "\n# policies are free\n")
    assert _hash_of_tree(tree) == base  # networks are not part of the pinned evaluation
    go1 = _hash_of_tree(tree, "go1")
    (tree / "navlab/sim/bodies/go1_weights.py").write_text((tree / "navlab/sim/bodies/go1_weights.py").read_text() + "\n#\n")
    assert _hash_of_tree(tree) == base and _hash_of_tree(tree, "go1") != go1  # go1's modules count on go1 only
    (tree / "navlab/sim/env.py").write_text((tree / "navlab/sim/env.py").read_text() + "\n#\n")
    assert _hash_of_tree(tree) != base

"""The simulation layer runs with nothing but the numerical stack: every module of navlab.sim
imports, and an environment steps and trains, in a process where the lab layer, our other
libraries and the server stack cannot be imported (what a plain copy of the tree on a GPU machine
has). import-linter checks the static imports; this also catches `importlib.import_module("...")`."""

from __future__ import annotations

import subprocess
import sys

import pytest

from navlab.lab.processes import child_env

PROBE = r'''
import importlib, importlib.abc, pkgutil, sys

REFUSED = ("navlab.lab", "cards", "kkanbu", "servers", "sqlstore", "pydantic", "mcp", "sqlite_utils",
           "networkx", "anyio", "tomli_w", "starlette")

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if any(name == r or name.startswith(r + ".") for r in REFUSED):
            raise ImportError(f"the simulation layer imported {name}")
        return None

sys.meta_path.insert(0, Refuse())
import navlab.sim
names = sorted(m.name for m in pkgutil.walk_packages(navlab.sim.__path__, "navlab.sim."))
for name in names:
    importlib.import_module(name)

import jax
from navlab import make_env
from navlab.sim.train import bc
from navlab.sim.train.common import LoopConfig, fit
import dataclasses
import numpy as np
from navlab.sim.nets import NetworkSpec
env = make_env()
state = env.step(env.reset(jax.random.PRNGKey(0)), jax.numpy.zeros(3))
data = {"obs": np.random.default_rng(0).uniform(0, 1, (512, 75)).astype(np.float32),
        "action": np.zeros((512, 3), np.float32)}
cfg = dataclasses.replace(bc.default_config(), network=NetworkSpec(hidden=(16,)), warmup_steps=2, batch_size=64,
                          loop=LoopConfig(total_steps=8, steps_per_chunk=4))
assert fit(bc.make_trainer(cfg, data), jax.random.PRNGKey(0)).steps == 8
print(len(names), "modules", state.obs.shape)
'''


@pytest.mark.slow
def test_every_simulation_module_imports_and_runs_without_the_lab_or_server_stack(tmp_path):
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=child_env(JAX_PLATFORMS="cpu"))
    assert done.returncode == 0, done.stderr[-3000:]
    count, _, shape = done.stdout.strip().splitlines()[-1].partition(" modules ")
    assert int(count) >= 30 and shape == "(75,)"

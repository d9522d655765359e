"""Session-wide set-up: the labs' operator keys and witnesses live in a temporary folder, never in the
user's ~/.config (set in the environment, so the servers and workers the tests start find them too).
JAX keeps its compiled programs in one temporary folder for the whole run: the many job processes and
tests that compile the same trainers and evaluations compile each once (CI time). It is under /tmp,
which a jailed job sees as its own empty tmpfs: no jailed job reaches it (docs/architecture.md §9).
Under pytest-xdist (`-n 2`) each worker sets a key folder of its own, and all share the controller's JAX
cache (inherited through the environment; JAX writes its entries atomically)."""

from __future__ import annotations

import os
import tempfile

os.environ["NODRIFT_KEY_DIR"] = tempfile.mkdtemp(prefix="nodrift-test-keys-")
os.environ.pop("NODRIFT_WITNESS_DIR", None)
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="nodrift-test-jax-"))

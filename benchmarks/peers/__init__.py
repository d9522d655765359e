"""Peers: other projects' trainers on our tasks, side by side with ours (issue 17, item 5).

The wrappers here are ours; the peers' packages are an optional extra (``pip install -e ".[peers]"``),
never a dependency of navlab or the servers.
"""

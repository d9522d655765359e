"""navlab's simulation layer: the forest, LiDAR, bodies, planner, expert, networks, losses,
trainers, datasets, checkpoints, filters and the evaluation sweep, in pure-functional JAX.

It imports nothing of the lab layer (`navlab.lab`), cards, kkanbu or servers, and runs with only
JAX, optax, numpy (and mujoco for the go1 body): a plain copy of the tree on a GPU machine is
enough. Modules that define data formats say so in their docstrings. `config`, `errors`, `files`,
`sweep` and `filter_configs` (the filters' names and parameters) (and `cli_style`, the command
lines' help style) import no JAX, so the lab may use them in its
server processes.
"""

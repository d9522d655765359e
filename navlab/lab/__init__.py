"""navlab's lab layer: workspaces, the component registry, the envelope check, the review gate, the
toolkit, the job queue and its workers, the pipeline's job handlers and the launch rules (`NavLab`).

It never imports JAX in a server process: job handlers (`pipeline`, the diagnostics' bodies) import
`navlab.sim` inside the functions that run in worker processes. It may use `cards` and sqlstore,
and of the simulation layer only its JAX-free modules (`config`, `errors`, `files`, `sweep`, `cli_style`,
`filter_configs`) at
import time.
"""

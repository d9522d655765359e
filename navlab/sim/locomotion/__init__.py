"""The Go1's locomotion layer: the flat-floor joystick task, its PPO trainer, the policy file, reports.

Modules: ``physics`` (what the joystick env and the ``go1`` body share: the 48-D proprioception,
PD substeps, fall test), ``joystick`` (the training env), ``train`` (PPO; ``python -m
navlab.sim.locomotion.train``), ``weights`` (the shipped policy file), ``report`` (tracking report).
They depend only on numpy, jax, optax, mujoco and mujoco-mjx (matplotlib for the report's plot), so
they run on a bare GPU machine; nothing here imports at package import time.
"""

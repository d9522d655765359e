"""Training the Go1's locomotion policy: the flat-floor joystick task, its PPO trainer, reports.

Modules: ``joystick`` (the training env), ``train`` (PPO; ``python -m navlab.sim.locomotion.train``),
``options`` (the command-line options of train and report), ``report`` (tracking report). What the
training env shares with the ``go1`` body lives with the body: ``bodies.go1_model`` (the MJX model),
``bodies.go1_physics`` (48-D proprioception, PD substeps, fall test) and ``bodies.go1_weights`` (the
policy file). They depend only on numpy, jax, optax, mujoco and mujoco-mjx (matplotlib for the
report's plot), so they run on a bare GPU machine; nothing here imports at package import time.
"""

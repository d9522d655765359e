"""navlab's training core: shared trainer machinery and the offline trainers.

Modules: ``common`` (TrainingState, optimiser, datasets, the :class:`~navlab.sim.train.common.Trainer`
record, the host loop :func:`~navlab.sim.train.common.fit`, :func:`~navlab.sim.train.common.make_pure_train`),
``supervised`` (shared by ``bc`` = PIL control and ``trajectory`` = PIL trajectory + Pure Pursuit),
``iql``, ``errors``.

Online trainers slot in the same way: ``ppo.make_trainer(config, env)`` returns a ``Trainer``
whose ``train_chunk(state, key, data)`` does rollouts (vmapped env) + GAE + clipped-loss epochs in
one ``lax.scan``, with ``samples_per_step`` = env steps per iteration and ``evaluate`` = None (or a
fixed-forest success rate); ``dagger`` is a host loop of rounds that rolls out, relabels with the
expert, concatenates datasets and calls ``bc.make_trainer`` + ``fit`` again.
"""

"""What the stages share: the closed-loop engine and its inputs.

- :mod:`~rad2cli.engine.closed_loop`: planner and chunk specs, :func:`run_chunk`,
  :func:`closed_loop` over a backend (``rad2 sim run``, ``eval``, ``curate``, ``rl``);
- :mod:`~rad2cli.engine.clips`: which clips of a dataset (all, or a seeded sample);
- :mod:`~rad2cli.engine.checkpoints`: a run's generator and discriminator checkpoints;
- :mod:`~rad2cli.engine.samples`: open-loop training and evaluation samples (pretrain, eval);
- :mod:`~rad2cli.engine.recording`: rollout traces into a run's recording.

It sits below the stages (:mod:`rad2cli.recipes`, :mod:`rad2cli.rl`, :mod:`rad2cli.ablate`)
and imports none of them.
"""

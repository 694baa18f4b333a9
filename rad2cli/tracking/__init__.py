"""Run registry: every command that computes something is a run under ``runs/``.

- :mod:`~rad2cli.tracking.runs`: start, finish, list and find runs (``run.json``).
- :mod:`~rad2cli.tracking.metrics_log`: metrics appended as Parquet parts (``metrics/``).
- :mod:`~rad2cli.tracking.tags`: user tags and notes (``tags.json``).
- :mod:`~rad2cli.tracking.results`: a run's final values (last metrics, result tables).
- :mod:`~rad2cli.tracking.compare`, :mod:`~rad2cli.tracking.query` (DuckDB),
  :mod:`~rad2cli.tracking.lineage`, :mod:`~rad2cli.tracking.gc`,
  :mod:`~rad2cli.tracking.plot`: the ``rad2 runs`` commands over them.
"""

"""The stages of the chain, one module each, each a run: :mod:`~rad2cli.recipes.ingest`,
:mod:`~rad2cli.recipes.pretrain`, :mod:`~rad2cli.recipes.simulate` (``rad2 sim run``),
:mod:`~rad2cli.recipes.evaluate`, :mod:`~rad2cli.recipes.curate` and
:mod:`~rad2cli.recipes.demo` (the whole chain, rl and ablate included). RL is its own
package (:mod:`rad2cli.rl`), as is the ablation (:mod:`rad2cli.ablate`).
"""

"""``rad2 ablate`` cells over RL settings (``rl.*`` grid keys): train, then evaluate."""

from __future__ import annotations

from dataclasses import replace

from rad2cli.errors import Rad2InputError
from rad2cli.rl.config import RLConfig
from rad2cli.rl.train import train_rl


def run_ablation_cell(job) -> str:
    """``rad2 ablate`` cell runner for ``rl.*`` grids: train from the base pretrain run with
    the cell's RL overrides (``job.budget`` batches), then evaluate the result on the
    curated dataset's eval subsets; returns the eval run id."""
    from rad2cli.recipes.evaluate import evaluate
    from rad2cli.overrides import apply_overrides

    if job.dataset is None:
        raise Rad2InputError("rl cells need --dataset CURATED (a rad2 curate dataset)", field="dataset")
    cfg = apply_overrides(RLConfig(baselines=False), [*job.rl_set, *job.cell.rl], option="--grid")
    if job.budget is not None:
        cfg = replace(cfg, batches=int(job.budget), minutes=None)
    ds = job.dataset.split(":")[0]
    rl_id, _, _ = train_rl(ds, job.base, cfg, seed=job.seed, argv=list(job.argv) if job.argv else None,
                           parent_runs=(job.ablation,), on_event=job.on_event)
    run_id, _, _ = evaluate(rl_id, f"{ds}:eval", clips=job.clips, cfg=job.eval_cfg, seed=job.seed,
                            on_event=job.on_event, argv=list(job.argv) if job.argv else None,
                            parent_runs=(job.ablation,), extra_config={"ablate": job.tag})
    return run_id

"""``rad2 demo``: the whole chain on a tiny budget — every stage runs, each run finishes
with its parents, and the headline table compares RAD-2 with its baselines."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_the_whole_chain_runs_and_links_its_runs(rad2_home):
    from rad2cli.recipes.demo import DemoConfig, run_demo

    cfg = DemoConfig(clips=40, val_clips=6, epochs=1, max_steps=4, eval_clips=4, candidates=4, curate_rollouts=2,
                     curate_eval_clips=2, rl_batches=1, rl_clips_per_batch=2, rl_val_clips=2, rl_scorer_clips=2,
                     rl_scorer_steps=2, ablate_M=(2, 4), ablate_preset=None)
    out = run_demo(cfg, seed=0)
    runs = {k: out[k] for k in ("pretrain", "eval", "curate", "rl", "ablate")}
    info = {k: json.loads((rad2_home / "runs" / v / "run.json").read_text()) for k, v in runs.items()}
    assert all(i["status"] == "finished" for i in info.values()), {k: i["status"] for k, i in info.items()}
    assert info["rl"]["parents"]["runs"][0] == out["pretrain"]
    assert out["curated"].split("@")[0] == "demo-curated" and out["curated"] in info["rl"]["parents"]["datasets"]
    assert {"rad2 (last)", "IL (random candidate)", "G + supervised scorer", "pdm"} <= set(out["rl_headline"].method)
    (abl_id, table, keys), = out["ablations"]
    assert keys == ("candidates",) and sorted(int(m) for m in table.candidates) == [2, 4]

"""``benchmarks/rl_controls.py``: each variant is paired with the baselines of its own
supervised scorer (matched by the runs' ``scorer_key``), and the first variant of each
scorer's settings is the one that evaluates them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pandas as pd
import pytest

_bench = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(_bench))  # rl_controls imports its sibling rl_results
_spec = importlib.util.spec_from_file_location("rl_controls", _bench / "rl_controls.py")
rl_controls = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rl_controls)


def _rl_run(key: str, baselines: bool, seed: int, collided: dict[str, list[int]] | None = None, fail: bool = False,
            config: dict | None = None) -> str:
    """A finished (or failed) rl run of scorer ``key`` (and ``config``) whose rollouts on
    safety clips c0..c3 collide where ``collided[planner]`` says (no rollouts: None)."""
    from rad2cli.tracking.runs import start_run

    with start_run("rl", config={**(config or {}), "scorer_key": key, "baselines": baselines}, seed=seed) as run:
        if collided is not None:
            rows = [{"planner": p, "group": "safety", "clip_id": f"c{i}", "collided": i in hits, "off_road": False,
                     "rho": 0.5 if i in hits else 1.0} for p, hits in collided.items() for i in range(4)]
            (run.path / "results").mkdir()
            pd.DataFrame(rows).to_parquet(run.path / "results" / "rollouts.parquet")
        if fail:
            raise RuntimeError("crashed")
    return run.id


def test_each_variant_is_paired_with_its_own_scorers_baselines(rad2_home):
    scorer_k1 = {"G + supervised scorer": [0, 1], "IL (random candidate)": [0, 1, 2, 3]}
    scorer_k2 = {"G + supervised scorer": [2, 3], "IL (random candidate)": [0, 1, 2, 3]}
    a = _rl_run("k1", True, 0, {"rad2 (last)": [1], **scorer_k1})
    b = _rl_run("k1", False, 0, {"rad2 (last)": [0]})
    c = _rl_run("k2", False, 0, {"rad2 (last)": [2]})
    _rl_run("k2", True, 0, {"rad2 (last)": [], **scorer_k2})
    with pytest.raises(RuntimeError):
        _rl_run("k2", True, 0, {"rad2 (last)": [], "G + supervised scorer": [0, 1, 2, 3]}, fail=True)
    d = _rl_run("k3", False, 0, {"rad2 (last)": [3]})  # no run of its scorer has baselines

    found = rl_controls.baseline_runs([a, b, c, d])
    assert found[:2] == [a, a] and found[2] not in (None, c) and found[3] is None
    runs = {"x": b, "y": c, "z": d}
    rolls = {v: pd.read_parquet(Path(rad2_home) / "runs" / r / "results" / "rollouts.parquet").assign(seed=0)
             for v, r in runs.items()}
    bases = {v: rl_controls.baseline_rollouts(rl_controls.baseline_runs([r])) for v, r in runs.items()}
    scorer = "G + supervised scorer"
    assert set(bases["x"].planner) == set(scorer_k1) and bases["z"].empty
    assert rl_controls.baseline_safety_rate(bases["x"])[scorer] == {"mean": 0.5, "std": 0.0}
    assert rl_controls.baseline_safety_rate(bases["z"]) == {}
    out = rl_controls.paired(rolls, [("x", "y")], bases)
    # x's D collides on c0 only, its scorer (k1) on c0, c1; y's D on c2 only, its scorer (k2) on c2, c3
    assert out["x vs " + scorer] == {"pairs": 4, "both": 1, "only rad2 (last)": 0, f"only {scorer}": 1,
                                     "mcnemar_exact_p": 1.0}
    assert out["y vs " + scorer] == {"pairs": 4, "both": 1, "only rad2 (last)": 0, f"only {scorer}": 1,
                                     "mcnemar_exact_p": 1.0}
    assert out["x vs y"]["only rad2 (last) [x]"] == 1 and out["x vs y"]["only rad2 (last) [y]"] == 1
    assert "z vs " + scorer not in out and "z vs IL (random candidate)" not in out
    # the same pairing on another event: here progress ratio 1.0 is reached exactly where no collision is
    reached = rl_controls.paired({v: r.assign(ep_reached=r.rho >= 1.0) for v, r in rolls.items()}, [("x", "y")],
                                 {v: b.assign(ep_reached=b.rho >= 1.0) for v, b in bases.items()}, "safety",
                                 "ep_reached")
    assert reached["x vs " + scorer] == {"pairs": 4, "both": 2, "only rad2 (last)": 1, f"only {scorer}": 0,
                                         "mcnemar_exact_p": 1.0}


def test_the_first_variant_of_each_scorer_evaluates_the_baselines():
    variants = ["branch_group_prox_mix2", "cv_anchor", "branch_anchor_alone_mix2", "cv_branch_group_prox_mix2",
                "shared_encoder", "defaults"]
    assert rl_controls.first_of_each_scorer(variants, 16, []) == [True, True, False, False, True, False]
    # an override every variant shares does not split them
    assert rl_controls.first_of_each_scorer(["defaults", "cv_anchor"], 16, ["scorer_steps=10"]) == [True, True]
    assert rl_controls.first_of_each_scorer(["defaults", "branch"], 16, ["rule_labels=cv"]) == [True, False]


def test_reuse_takes_a_run_without_baselines_where_its_scorers_baselines_exist(rad2_home, monkeypatch):
    """``--reuse``: a variant that must evaluate the baselines takes a finished run of its
    settings that did not where another finished run of the same scorer did, and only then."""
    from dataclasses import asdict, replace
    from types import SimpleNamespace

    import rad2cli.data.store as store
    from rad2cli.rl.config import RLConfig
    from rad2cli.tracking.runs import start_run

    monkeypatch.setattr(store, "open_dataset", lambda name: SimpleNamespace(ref="d@v1"))
    with start_run("pretrain") as gen:
        pass
    branch = RLConfig(batches=16, eval_every=16, credit="branch")

    def rl(cfg, key):
        return _rl_run(key, cfg.baselines, 0, config={**asdict(cfg), "dataset": "d@v1", "generator_run": gen.id})

    trained = rl(replace(branch, baselines=False), "k1")
    assert rl_controls.finished_run("d", gen.id, replace(branch, baselines=False), 0) == trained
    assert rl_controls.finished_run("d", gen.id, branch, 0) is None  # no run of scorer k1 has baselines
    rl(RLConfig(batches=1, eval_every=1), "k2")  # another scorer's baselines do not count
    assert rl_controls.finished_run("d", gen.id, branch, 0) is None
    rl(RLConfig(batches=1, eval_every=1), "k1")
    assert rl_controls.finished_run("d", gen.id, branch, 0) == trained
    assert rl_controls.finished_run("d", gen.id, replace(branch, credit="rollout"), 0) is None

"""The RL recipe's result tables: the paper's Tab. 1 layout, the model-selection score, and
one planner rolled out over a scene (the evaluation loop every table is built from)."""

from __future__ import annotations

import numpy as np
import pandas as pd

HEADLINE_SAFETY = ("CR", "AF-CR", "Safety@1", "Safety@2")
HEADLINE_EFFICIENCY = ("EP-Mean", "EP@1.0", "EP@0.9")


def composite(metrics: pd.DataFrame, planner: str) -> float:
    """The paper's model-selection score 2·Safety@1 + EP@1.0 of ``planner`` over all clips."""
    row = metrics[(metrics.planner == planner) & (metrics.clips == "all")].iloc[0]
    return float(2 * row["Safety@1"] + row["EP@1.0"])


def selection_score(rollouts: pd.DataFrame, planner: str, off_road: str = "ignore") -> float:
    """:func:`composite` of ``planner`` from its rollouts table (``rollout_table``); with
    ``off_road`` "fail" a clip that left the drivable area counts as not safe (its min TTC
    read as 0), so a policy cannot buy Safety@1 by leaving the road."""
    from rad2cli.sim.results import metrics_table

    r = rollouts[rollouts.planner == planner]
    if off_road == "fail":
        r = r.assign(min_ttc=np.where(r.off_road.to_numpy(bool), 0.0, r.min_ttc.to_numpy(np.float64)))
    return composite(metrics_table(r), planner)


def headline(metrics: pd.DataFrame) -> pd.DataFrame:
    """Paper Tab. 1 layout: one row per method; safety metrics on the safety subset,
    efficiency metrics on the efficiency subset."""
    rows = []
    for p in dict.fromkeys(metrics.planner):
        m = metrics[metrics.planner == p]
        s, e = m[m.clips == "safety"], m[m.clips == "efficiency"]
        row = {"method": p}
        for k in HEADLINE_SAFETY:
            row[f"safety {k}"] = float(s[k].iloc[0]) if len(s) else float("nan")
        for k in HEADLINE_EFFICIENCY:
            row[f"efficiency {k}"] = float(e[k].iloc[0]) if len(e) else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def policy_table(scene, provider, planner, cfg_env, select, seed, groups, env_batch, trace=0):
    """Roll ``planner`` out once on every clip of ``scene`` in chunks of ``env_batch``
    environments; returns (rollouts table, traces of the first ``trace`` clips)."""
    from rad2cli.sim.results import rollout_table
    from rad2cli.sim.rollout import run_closed_loop

    tables, traces = [], []
    for lo in range(0, scene.num_clips, env_batch):
        idx = np.arange(lo, min(lo + env_batch, scene.num_clips))
        want = [i for i in range(len(idx)) if lo + i < trace]
        res, tr = run_closed_loop(scene, planner, cfg_env, scene_idx=idx, select=select, seed=seed, provider=provider,
                                  trace_envs=want, record_candidates=False)
        tables.append(rollout_table(scene, res, planner=planner.name, groups=groups))
        traces.extend(tr)
    return pd.concat(tables, ignore_index=True), traces

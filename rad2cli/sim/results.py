"""Closed-loop results: per-rollout table, metrics table by objective group, and their files.

A rollout's ``group`` is its clip's objective: given by the caller (a curated subset
says it) or hinted by the scenario family (:mod:`rad2cli.data.objectives`).

Where some clip carries traffic signals the rollout table gains ``ran_red`` and
``false_stop`` (1.0 / 0.0, NaN for the clips without signals; :mod:`rad2cli.sim.signals`)
and the metrics table ``RLR`` and ``FSR``, their means over the rollouts of clips with
signals (NaN when none has them). Scenes without signals get neither, so their tables
are as they were.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rad2cli.data.objectives import scenario_objective
from rad2cli.sim.env import RolloutResult
from rad2cli.sim.metrics import CLOSED_LOOP_METRICS, METRICS, closed_loop_metrics
from rad2cli.sim.rewards import RewardConfig, rollout_rewards
from rad2cli.sim.scene import SceneBatch
from rad2cli.sim.signals import SignalRules, signal_infractions

GROUPS = ("safety", "efficiency", "other")


def rollout_table(scene: SceneBatch, res: RolloutResult, rewards: RewardConfig = RewardConfig(),
                  planner: str | None = None, groups: dict[str, str] | None = None,
                  rollout_idx: np.ndarray | None = None) -> pd.DataFrame:
    """One row per rollout: clip, outcome, progress ratio and the paper's rewards.

    groups: clip id → objective ("safety"/"efficiency"), e.g. from a curated subset;
    clips not in it get their scenario family's hint.
    """
    rw = rollout_rewards(res, rewards)
    rho = rw["rho"]
    clips = [scene.clips[i] for i in res.scene_idx]
    groups = groups or {}
    df = pd.DataFrame({
        "clip_id": [c.clip_id for c in clips],
        "scenario": [c.scenario for c in clips],
        "group": [groups.get(c.clip_id) or scenario_objective(c.scenario) for c in clips],
        "rollout": np.zeros(len(clips), np.int64) if rollout_idx is None else np.asarray(rollout_idx),
        "env": np.arange(len(res.scene_idx)),
        "steps": res.steps,
        "decisions": res.decisions,
        "replans": res.replans if res.replans is not None else np.zeros(len(clips), np.int64),
        "collided": res.collided,
        "at_fault": res.at_fault,
        "collision_step": res.collision_step,
        "off_road": res.off_road,
        "min_ttc": res.min_ttc,
        "progress_m": res.progress,
        "expert_progress_m": res.expert_progress,
        "rho": rho,
        "r_coll": rw["r_coll"],
        "r_eff": rw["r_eff"],
        "reward": rw["total"],
    })
    if scene.signals is not None and scene.signals.any and res.step_state is not None:
        df["ran_red"], df["false_stop"] = signal_columns(scene, res)
    if planner is not None:
        df.insert(0, "planner", planner)
    return df


def signal_columns(scene: SceneBatch, res: RolloutResult, rules: SignalRules = SignalRules()
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(ran_red, false_stop) per rollout (B,) as 1.0 / 0.0, NaN where the clip has no signal."""
    s = np.asarray(res.scene_idx, np.int64)
    T = res.step_state.shape[1]
    start = res.start if res.start is not None else np.zeros(len(s), np.int64)
    steps = res.step_mask | (np.arange(T)[None] == start[:, None])
    red, stop = signal_infractions(res.step_state, steps, scene.ego_log[s, :T], scene.ego_valid[s, :T],
                                   scene.signals, s, scene.dt, rules)
    has = scene.signals.has(s)
    return np.where(has, red, np.nan), np.where(has, stop, np.nan)


def metrics_table(rollouts: pd.DataFrame, by: tuple[str, ...] = ("planner",)) -> pd.DataFrame:
    """Closed-loop metrics per planner (or other keys) over all clips and per scenario group."""
    rows = []
    keys = [k for k in by if k in rollouts.columns]
    groups = rollouts.groupby(keys, sort=False) if keys else [((), rollouts)]
    for key, df in groups:
        key = key if isinstance(key, tuple) else (key,)
        for part, sub in [("all", df)] + [(g, df[df.group == g]) for g in GROUPS]:
            if len(sub) == 0 or (part == "other" and len(sub) == len(df)):
                continue  # objective rows whenever present (tables by objective line up); "other" only as a part
            out = {
                "min_ttc": sub.min_ttc.to_numpy(), "collided": sub.collided.to_numpy(),
                "at_fault": sub.at_fault.to_numpy(), "off_road": sub.off_road.to_numpy(), "rho": sub.rho.to_numpy(),
            }
            m = closed_loop_metrics(out)
            for col, name in (("ran_red", "RLR"), ("false_stop", "FSR")):
                if col in sub:
                    v = sub[col].to_numpy(np.float64)
                    m[name] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
            rows.append({**dict(zip(keys, key)), "clips": part, "n": len(sub), **m,
                         "reward": float(sub.reward.mean())})
    return pd.DataFrame(rows)


def write_tables(folder: Path, tables: dict[str, pd.DataFrame]) -> None:
    """Each table as Parquet and Markdown under ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, df in tables.items():
        df.to_parquet(folder / f"{name}.parquet", index=False, write_page_checksum=True)
        (folder / f"{name}.md").write_text(to_markdown(df) + "\n")


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.3f}"
    return str(v)


def to_markdown(df: pd.DataFrame) -> str:
    head = "| " + " | ".join(df.columns) + " |"
    sep = "|" + "|".join("---" for _ in df.columns) + "|"
    body = ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([head, sep] + body)


def print_table(df: pd.DataFrame, title: str | None = None, console=None) -> None:
    """A metrics table on screen (Rich), arrows marking the better direction."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    t = Table(title=title)
    for c in df.columns:
        info = METRICS.get(c)
        t.add_column(c + ("" if info is None else (" ↑" if info.higher_is_better else " ↓")), justify="right")
    for row in df.itertuples(index=False):
        t.add_row(*[_fmt(v) for v in row])
    console.print(t)


CLOSED_LOOP_NAMES = tuple(m.name for m in CLOSED_LOOP_METRICS)

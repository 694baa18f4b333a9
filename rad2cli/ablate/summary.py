"""The ablation's report: per-cell mean ± std over seeds, the paper-style table, and curves.

Summary (pure, :func:`summarize`): per cell, mean and sample standard deviation
(ddof = 1; none for one seed) of each metric over its seeds, from the closed-loop row
of the evaluated policy (the first planner of the child's table unless ``planner`` is
given) and the chosen clip group (``all`` / ``safety`` / ``efficiency``). The best
mean per column (lowest for CR / AF-CR, highest otherwise) is bold. Curves: one PNG per
metric against the first varied key, and the same curves in the run's Rerun recording.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

TABLE_METRICS = ("CR", "AF-CR", "Safety@1", "Safety@2", "EP-Mean", "EP@1.0", "EP@0.9")
"""Columns of the ablation table (paper order)."""
COMPUTE_METRICS = ("minADE", "decisions_per_s")
"""Inference-compute columns, shown where the cells measured them (rad2cli.ablate.compute)."""
LOWER_IS_BETTER = frozenset({"CR", "AF-CR", "OR", "minADE"})


def shown_metrics(table) -> tuple[str, ...]:
    """:data:`TABLE_METRICS`, then the :data:`COMPUTE_METRICS` ``table`` (results or summary) has."""
    return TABLE_METRICS + tuple(m for m in COMPUTE_METRICS if m in table.columns)


def select_row(closed_loop, clips_group: str = "all", planner: str | None = None) -> dict:
    """The reported row of a child's closed-loop table (the policy's row by default)."""
    df = closed_loop
    if not len(df):
        raise ValueError("empty closed-loop table")
    name = planner if planner is not None else str(df["planner"].iloc[0])
    rows = df[(df["planner"] == name) & (df["clips"] == clips_group)]
    if not len(rows):
        groups = sorted(set(df.loc[df["planner"] == name, "clips"]))
        raise ValueError(f"no closed-loop row for planner {name!r}, clips {clips_group!r} (has {groups or 'none'})")
    return rows.iloc[0].to_dict()


def summarize(results, keys: tuple[str, ...], metrics: tuple[str, ...] | None = None):
    """Per-cell mean / std over seeds.

    ``results``: one row per cell × seed with ``cell`` (label), one column per grid key,
    ``seed``, ``status`` (finished / failed / ...), ``run``, ``error`` and the metrics (NaN
    where the cell did not finish). Returns one row per cell in first-seen order:
    ``cell``, the keys, ``seeds`` (finished), ``failed`` (count), ``runs``, ``error`` (first),
    and ``<metric>`` (mean) / ``<metric>_std`` (sample std, NaN for < 2 seeds)."""
    import numpy as np
    import pandas as pd

    metrics = shown_metrics(results) if metrics is None else metrics
    out = []
    for label, df in results.groupby("cell", sort=False):
        ok = df[df["status"] == "finished"]
        row = {"cell": label, **{k: df[k].iloc[0] for k in keys}, "seeds": int(len(ok)),
               "failed": int((df["status"] != "finished").sum()), "runs": ",".join(str(r) for r in df["run"] if r),
               "error": next((str(e) for e in df["error"] if isinstance(e, str) and e), "")}
        for m in metrics:
            v = ok[m].to_numpy(dtype=np.float64) if len(ok) else np.zeros(0)
            row[m] = float(v.mean()) if len(v) else math.nan
            row[f"{m}_std"] = float(v.std(ddof=1)) if len(v) >= 2 else math.nan
        out.append(row)
    return pd.DataFrame(out)


def best_cells(summary, metrics: tuple[str, ...] | None = None, digits: int = 3) -> dict[str, set[int]]:
    """Row positions holding the best mean per metric, compared as printed (``digits``
    decimals; ties all bold); NaN never best."""
    import numpy as np

    best = {}
    for m in shown_metrics(summary) if metrics is None else metrics:
        v = summary[m].to_numpy(dtype=np.float64)
        if not np.isfinite(v).any():
            best[m] = set()
            continue
        v = np.round(v, digits)  # ties as printed are all bold
        target = np.nanmin(v) if m in LOWER_IS_BETTER else np.nanmax(v)
        best[m] = {i for i in range(len(v)) if np.isfinite(v[i]) and v[i] == target}
    return best


def format_cell(mean: float, std: float, digits: int = 3) -> str:
    """``0.337 ± 0.012``; the mean alone for one seed; ``failed`` for a cell without results."""
    if not math.isfinite(mean):
        return "failed"
    return f"{mean:.{digits}f}" if not math.isfinite(std) else f"{mean:.{digits}f} ± {std:.{digits}f}"


def table_rows(summary, keys: tuple[str, ...], bold: Callable[[str], str],
               metrics: tuple[str, ...] | None = None) -> tuple[list[str], list[list[str]]]:
    """Header and text rows of the table: the keys, seeds, the metrics (best bold via ``bold``), status."""
    metrics = shown_metrics(summary) if metrics is None else metrics
    best = best_cells(summary, metrics)
    header = [*keys, "seeds", *metrics, "status"]
    rows = []
    for i, r in enumerate(summary.to_dict("records")):
        cells = [str(r[k]) for k in keys] + [str(r["seeds"])]
        for m in metrics:
            text = format_cell(r[m], r[f"{m}_std"])
            cells.append(bold(text) if i in best[m] else text)
        status = "ok" if not r["failed"] else f"{r['failed']} failed: {r['error']}"[:120]
        cells.append(status)
        rows.append(cells)
    return header, rows


def to_markdown(summary, keys: tuple[str, ...], title: str | None = None) -> str:
    header, rows = table_rows(summary, keys, lambda s: f"**{s}**")
    arrows = {m: (" ↓" if m in LOWER_IS_BETTER else " ↑") for m in shown_metrics(summary)}
    head = [h + arrows.get(h, "") for h in header]
    lines = ([f"**{title}**", ""] if title else []) + ["| " + " | ".join(head) + " |",
                                                         "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def print_summary(summary, keys: tuple[str, ...], title: str | None = None, console=None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = console or Console()
    header, rows = table_rows(summary, keys, lambda s: f"[bold]{s}[/bold]")
    t = Table(title=title)
    for h in header:
        arrow = "" if h not in shown_metrics(summary) else (" ↓" if h in LOWER_IS_BETTER else " ↑")
        t.add_column(h + arrow, justify="left" if h == "status" else "right")
    for row in rows:
        t.add_row(*[c if c.startswith("[bold]") else escape(c) for c in row])
    console.print(t)


def _numeric(values: list[str]):
    try:
        return [float(v) for v in values]
    except ValueError:
        return None


def plot_curves(summary, keys: tuple[str, ...], folder: Path, metrics: tuple[str, ...] | None = None) -> list[Path]:
    """One PNG per metric against the first varied key (one line per combination of the
    others; error bars = std over seeds). Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    metrics = shown_metrics(summary) if metrics is None else metrics
    x_key, rest = keys[0], keys[1:]
    written = []
    groups = summary.groupby(list(rest), sort=False) if rest else [((), summary)]
    groups = list(groups)
    for m in metrics:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for gkey, df in groups:
            xs = [str(v) for v in df[x_key]]
            num = _numeric(xs)
            x = np.asarray(num) if num is not None else np.arange(len(xs))
            y, e = df[m].to_numpy(np.float64), np.nan_to_num(df[f"{m}_std"].to_numpy(np.float64))
            gk = gkey if isinstance(gkey, tuple) else (gkey,)
            label = " ".join(f"{k}={v}" for k, v in zip(rest, gk)) or None
            ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=label)
            if num is not None and len(x) > 2 and x.min() > 0 and x.max() / x.min() >= 8:
                ax.set_xscale("log", base=2)  # M = 8 .. 128: evenly spaced doublings
                ax.minorticks_off()
            if num is None or len(x) <= 12:
                ax.set_xticks(x, xs)
        ax.set_xlabel(x_key)
        ax.set_ylabel(m + (" ↓" if m in LOWER_IS_BETTER else " ↑"))
        ax.grid(alpha=0.3)
        if rest:
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = folder / f"{m.replace('@', '_at_').replace('-', '_')}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def record_curves(path: Path, recording_id: str, summary, keys: tuple[str, ...],
                  metrics: tuple[str, ...] | None = None) -> None:
    """The same curves in the run's Rerun recording: ``ablation/<metric>[/<others>]`` Scalars on a
    timeline named by the first varied key (its values when they are integers, else their index)."""
    import numpy as np

    try:
        import rerun as rr

        from rad2cli.viz.recording import Recorder
    except ImportError:  # no viewer package: the plots and tables still are
        return

    metrics = shown_metrics(summary) if metrics is None else metrics
    x_key, rest = keys[0], keys[1:]
    timeline = x_key.replace("/", "_")
    with Recorder(path, recording_id, "train") as rec:
        groups = list(summary.groupby(list(rest), sort=False)) if rest else [((), summary)]
        for gkey, df in groups:
            xs = [str(v) for v in df[x_key]]
            num = _numeric(xs)
            ints = num is not None and all(float(v).is_integer() for v in num)
            seq = np.asarray([int(v) for v in num] if ints else range(len(xs)), dtype=np.int64)
            gk = gkey if isinstance(gkey, tuple) else (gkey,)
            suffix = "/".join(rr.escape_entity_path_part(f"{k}={v}") for k, v in zip(rest, gk))
            for m in metrics:
                y = df[m].to_numpy(np.float64)
                ok = np.isfinite(y)
                if not ok.any():
                    continue
                ent = "ablation/" + rr.escape_entity_path_part(m) + (f"/{suffix}" if suffix else "")
                rec.stream.log(ent, rr.SeriesLines(names=m), static=True)
                rec.stream.send_columns(ent, indexes=[rr.TimeColumn(timeline, sequence=seq[ok])],
                                        columns=rr.Scalars.columns(scalars=y[ok]))
        for m in metrics:
            rec.add_plot(f"ablation/{rr.escape_entity_path_part(m)}", f"{m} vs {x_key}")


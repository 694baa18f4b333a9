"""Hand-made run and dataset folders for the tracking tests (no training needed).

Imported by tests/tracking/* and tests/cli/test_runs_cli.py (which puts this folder on
sys.path).
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rad2cli.tracking.metrics_log import METRICS_SCHEMA, MetricsWriter


def make_run(home: Path, run_id: str, command: str = "pretrain", *, status: str = "finished",
             config: dict | None = None, parents: dict | None = None, outputs: dict | None = None,
             metrics: list[tuple[int, str, float]] = (), legacy_metrics: bool = False,
             results: dict[str, pd.DataFrame] | None = None, start: str = "2026-01-01T00:00:00Z",
             end: str | None = "2026-01-01T01:00:00Z", pid: int | None = None, staged: bool = False,
             payload_bytes: int = 0) -> Path:
    """A run folder under ``home/runs`` as the tracker writes it."""
    d = home / "runs" / (".staging" if staged else "") / run_id
    d.mkdir(parents=True)
    info = {"id": run_id, "command": command, "argv": ["rad2", command], "status": status, "start": start,
            "end": end, "config": config or {}, "seed": 0, "git": {"commit": "abc", "dirty": False},
            "packages": {}, "parents": {"datasets": [], "runs": [], **(parents or {})}, "pid": pid,
            "host": "test", "error": None}
    if outputs:
        info["outputs"] = outputs
    (d / "run.json").write_text(json.dumps(info))
    if metrics:
        s, n, v = zip(*metrics)
        t = pa.table({"step": list(s), "name": list(n), "value": list(v)}, schema=METRICS_SCHEMA)
        if legacy_metrics:
            pq.write_table(t, d / "metrics.parquet")
        else:
            w = MetricsWriter(d / "metrics")
            for step, name, value in metrics:
                w.log(step, {name: value})
            w.close()
    for name, df in (results or {}).items():
        (d / "results").mkdir(exist_ok=True)
        df.to_parquet(d / "results" / f"{name}.parquet", index=False)
    if payload_bytes:
        (d / "checkpoints").mkdir()
        (d / "checkpoints" / "last.safetensors").write_bytes(b"\0" * payload_bytes)
    return d


def make_dataset(home: Path, name: str, version: str, *, parents: list[str] = (), run_id: str | None = None,
                 clips: int = 4, source: str = "synthetic", payload_bytes: int = 100) -> Path:
    """A dataset version folder (manifest + a dummy table file) under ``home/datasets``."""
    d = home / "datasets" / name / version
    d.mkdir(parents=True)
    m = {"name": name, "version": version, "schema_version": 1, "created": "2026-01-01T00:00:00Z",
         "source": {"name": source, "params": {}}, "parents": list(parents), "run_id": run_id,
         "row_counts": {"clips": clips, "tracks": 0, "map": 0}}
    (d / "manifest.json").write_text(json.dumps(m))
    (d / "clips.parquet").write_bytes(b"\0" * payload_bytes)
    return d


def chain(home: Path) -> dict[str, str]:
    """ingest → demo@v1 → pretrain → curate → cur@v2 → rl → eval, plus a failed
    pretrain with an eval of it (kept) and a killed run nobody names.

    Returns the role → ref map.
    """
    r = {"ingest": "20260101-000000-ingest-synthetic-aaaa", "pre": "20260101-000100-pretrain-bbbb",
         "curate": "20260101-000200-curate-cccc", "rl": "20260101-000300-rl-dddd",
         "eval": "20260101-000400-eval-eeee", "bad_pre": "20260101-000500-pretrain-ffff",
         "bad_eval": "20260101-000600-eval-gggg", "lone": "20260101-000700-sim-run-hhhh",
         "demo": "demo@v1aaaaaaaaaa", "cur": "cur@v2bbbbbbbbbb"}
    make_run(home, r["ingest"], "ingest synthetic", outputs={"datasets": [r["demo"]]})
    make_dataset(home, "demo", "v1aaaaaaaaaa", run_id=r["ingest"], payload_bytes=1000)
    make_run(home, r["pre"], "pretrain", parents={"datasets": [r["demo"]]})
    make_run(home, r["curate"], "curate", parents={"datasets": [r["demo"]], "runs": [r["pre"]]},
             outputs={"datasets": [r["cur"]]})
    make_dataset(home, "cur", "v2bbbbbbbbbb", parents=[r["demo"]], run_id=r["curate"], payload_bytes=500)
    make_run(home, r["rl"], "rl", parents={"datasets": [r["cur"]], "runs": [r["pre"]]})
    make_run(home, r["eval"], "eval", parents={"datasets": [r["demo"]], "runs": [r["rl"]]})
    make_run(home, r["bad_pre"], "pretrain", status="failed", parents={"datasets": [r["demo"]]}, payload_bytes=300)
    make_run(home, r["bad_eval"], "eval", parents={"datasets": [r["demo"]], "runs": [r["bad_pre"]]})
    make_run(home, r["lone"], "sim run", status="interrupted", parents={"datasets": [r["demo"]]}, payload_bytes=2000)
    return r

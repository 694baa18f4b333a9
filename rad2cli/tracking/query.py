"""SQL over all runs with DuckDB: the ``runs``, ``metrics`` and ``results`` views.

- ``runs``: one row per run — ``run_id, command, status, start, end`` (UTC
  timestamps), ``seed, host, pid, error, git_commit, git_dirty, parent_runs,
  parent_datasets, output_datasets`` (lists of text), ``note`` (the latest), ``path``;
  then one ``tag_<KEY>`` column per tag key and one ``config_<key>`` column per
  flattened config key (nested keys joined by ``_``: ``config_model_dim``). A config
  column holds BOOLEAN, BIGINT, DOUBLE or VARCHAR, whichever fits every run's value;
  lists and mixed values are JSON text.
- ``metrics``: ``step, name, value, run_id`` — every logged metric of every run,
  read straight from the runs' Parquet parts.
- ``results``: ``run_id, table_name`` and the columns of every run's
  ``results/<table_name>.parquet`` (the union by column name; NULL where a table lacks
  a column). A result table's own ``run_id`` / ``table_name`` column is renamed
  ``row_run_id`` / ``row_table_name``.

Example: ``select run_id, value from metrics where name = 'eval/safety/CR' order by value limit 5``.
Only the views a query names are built. A query DuckDB refuses raises
:class:`Rad2InputError` (one line).
"""

from __future__ import annotations

import json
import re
from datetime import datetime
from pathlib import Path

import pyarrow as pa

from rad2cli.errors import Rad2InputError
from rad2cli.tracking.flatten import flatten
from rad2cli.tracking.metrics_log import METRICS_SCHEMA, metric_files
from rad2cli.tracking.results import result_tables
from rad2cli.tracking.runs import list_runs

VIEWS = ("runs", "metrics", "results")


def _ts(s) -> datetime | None:
    if not s:
        return None
    try:
        return datetime.strptime(str(s), "%Y-%m-%dT%H:%M:%SZ")
    except ValueError:
        return None


def typed_column(values: list) -> pa.Array:
    """One Arrow column for values of one key across runs (None = absent)."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else (v if isinstance(v, str) else json.dumps(v, default=str))
                     for v in values], pa.string())


def runs_table(infos: list[dict]) -> pa.Table:
    """The ``runs`` view as an Arrow table (see the module docstring)."""
    cols: dict[str, pa.Array] = {}

    def text(key):
        return pa.array([None if i.get(key) is None else str(i.get(key)) for i in infos], pa.string())

    def refs(get):
        return pa.array([[str(x) for x in (get(i) or [])] for i in infos], pa.list_(pa.string()))

    cols["run_id"] = text("id")
    cols["command"] = text("command")
    cols["status"] = text("status")
    cols["start"] = pa.array([_ts(i.get("start")) for i in infos], pa.timestamp("us"))
    cols["end"] = pa.array([_ts(i.get("end")) for i in infos], pa.timestamp("us"))
    cols["seed"] = typed_column([i.get("seed") for i in infos])
    cols["host"] = text("host")
    cols["pid"] = typed_column([i.get("pid") for i in infos])
    cols["error"] = text("error")
    cols["git_commit"] = pa.array([(i.get("git") or {}).get("commit") for i in infos], pa.string())
    cols["git_dirty"] = pa.array([(i.get("git") or {}).get("dirty") for i in infos], pa.bool_())
    cols["parent_runs"] = refs(lambda i: (i.get("parents") or {}).get("runs"))
    cols["parent_datasets"] = refs(lambda i: (i.get("parents") or {}).get("datasets"))
    cols["output_datasets"] = refs(lambda i: (i.get("outputs") or {}).get("datasets"))
    cols["note"] = pa.array([((i.get("notes") or [{}])[-1]).get("text") for i in infos], pa.string())
    cols["path"] = text("path")
    tag_keys = sorted(set().union(*[(i.get("tags") or {}).keys() for i in infos])) if infos else []
    for k in tag_keys:
        cols.setdefault(f"tag_{k}", pa.array([(i.get("tags") or {}).get(k) for i in infos], pa.string()))
    flat = [flatten(i.get("config") or {}, sep="_") for i in infos]
    for k in sorted(set().union(*[f.keys() for f in flat])) if flat else []:
        cols.setdefault(f"config_{k}", typed_column([f.get(k) for f in flat]))
    return pa.table(cols)


def _mentions(sql: str, name: str) -> bool:
    return re.search(rf"\b{re.escape(name)}\b", sql, flags=re.IGNORECASE) is not None


def _metrics_view(con, infos: list[dict]) -> None:
    files, ids = [], []
    for i in infos:
        for p in metric_files(Path(i["path"])):
            files.append(str(p))
            ids.append(i["id"])
    if not files:
        con.register("metrics", METRICS_SCHEMA.append(pa.field("run_id", pa.string())).empty_table())
        return
    con.register("__metric_files", pa.table({"filename": files, "run_id": ids}))
    con.read_parquet(files, filename=True, union_by_name=True).create_view("__metric_rows")
    con.execute("create view metrics as select r.step::BIGINT as step, r.name, r.value::DOUBLE as value, f.run_id "
                "from __metric_rows r join __metric_files f on r.filename = f.filename")


def _results_view(con, infos: list[dict]) -> None:
    files, ids, names = [], [], []
    for i in infos:
        for name, p in result_tables(Path(i["path"])).items():
            files.append(str(p))
            ids.append(i["id"])
            names.append(name)
    if not files:
        con.register("results", pa.table({"run_id": pa.array([], pa.string()), "table_name": pa.array([], pa.string())}))
        return
    con.register("__result_files", pa.table({"filename": files, "run_id": ids, "table_name": names}))
    rel = con.read_parquet(files, filename=True, union_by_name=True)
    rel.create_view("__result_rows")
    sel = []
    for c in rel.columns:
        if c == "filename":
            continue
        alias = f"row_{c}" if c in ("run_id", "table_name") else c
        sel.append(f'r."{c}" as "{alias}"')
    con.execute("create view results as select f.run_id, f.table_name" + "".join(", " + s for s in sel) +
                " from __result_rows r join __result_files f on r.filename = f.filename")


def connect(sql: str = "runs metrics results", root: Path | None = None):
    """A DuckDB connection with the views that ``sql`` names."""
    import duckdb

    infos = list_runs(root)
    con = duckdb.connect()
    if _mentions(sql, "runs"):
        con.register("runs", runs_table(infos))
    if _mentions(sql, "metrics"):
        _metrics_view(con, infos)
    if _mentions(sql, "results"):
        _results_view(con, infos)
    return con


def run_query(sql: str, root: Path | None = None, retries: int = 2):
    """Run ``sql`` over the views; the answer as pandas. Bad SQL → :class:`Rad2InputError`."""
    import duckdb

    if not sql.strip():
        raise Rad2InputError("empty query", field="sql")
    for attempt in range(retries + 1):
        try:
            con = connect(sql, root)
            try:
                return con.execute(sql).fetch_df()
            finally:
                con.close()
        except duckdb.IOException as e:
            # A live run compacted its metric parts between listing and reading: list again.
            if attempt == retries:
                raise Rad2InputError(f"query failed: {e}".splitlines()[0], field="sql") from None
        except duckdb.Error as e:
            msg = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise Rad2InputError(f"bad query: {msg[:400]}", field="sql") from None
    raise AssertionError("unreachable")


def format_frame(df, fmt: str) -> str:
    """A query answer as ``csv`` or ``json`` (records; timestamps ISO-8601) text."""
    if fmt == "csv":
        return df.to_csv(index=False, date_format="%Y-%m-%dT%H:%M:%SZ")
    if fmt == "json":
        return json.dumps(json.loads(df.to_json(orient="records", date_format="iso")), indent=2) + "\n"
    raise Rad2InputError(f"unknown format {fmt!r}; expected table, csv or json", field="format")

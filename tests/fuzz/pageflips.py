"""Single-bit flips inside the pages of a dataset's Parquet files (the issue's acceptance
check): each flip must be refused by a reading command (one line, exit 2) or, where it
lands in bytes no value depends on, reported by ``rad2 datasets verify`` (exit 2).

    .venv/bin/python tests/fuzz/pageflips.py --flips 100 [--clips 8] [--consumer show|sim] [--seed 0]

Flips are split evenly over clips, tracks and map and uniform over the byte ranges of
each file's column chunks (dictionary and data pages with their headers). Prints a JSON summary; exit 1
when a flip was missed (neither refused nor reported) or ended in a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
os.environ.setdefault("RERUN_STRICT", "0")

from fuzzlib import cli, rad2_home  # noqa: E402

TABLE_FILES = ("clips.parquet", "tracks.parquet", "map.parquet")
CONSUMERS = {
    "show": ["datasets", "show", "seed", "--clips"],
    "sim": ["sim", "run", "--dataset", "seed", "--planner", "log_replay", "--record", "0"],
}


def page_ranges(path: Path) -> list[tuple[int, int]]:
    """[start, end) byte ranges of every column chunk's pages in a Parquet file."""
    import pyarrow.parquet as pq

    md = pq.ParquetFile(path).metadata
    out = []
    for g in range(md.num_row_groups):
        rg = md.row_group(g)
        for c in range(rg.num_columns):
            col = rg.column(c)
            start = col.dictionary_page_offset if col.has_dictionary_page else col.data_page_offset
            out.append((start, start + col.total_compressed_size))
    return out


def draw_flips(version: Path, n: int, seed: int) -> list[tuple[str, int, int]]:
    """``n`` (file, byte, bit): the flips split evenly over the three tables (the small
    clips table gets its share), uniform over each table's page bytes."""
    rng = np.random.default_rng([seed, 34])
    out = []
    for j, f in enumerate(TABLE_FILES):
        spans = page_ranges(version / f)
        sizes = np.array([b - a for a, b in spans], dtype=np.int64)
        edges = np.cumsum(sizes)
        k = n // len(TABLE_FILES) + (j < n % len(TABLE_FILES))
        for p in rng.integers(0, sizes.sum(), k):
            i = int(np.searchsorted(edges, p, side="right"))
            out.append((f, spans[i][0] + int(p - (edges[i] - sizes[i])), int(rng.integers(8))))
    return out


def run_flips(home: Path, flips: list[tuple[str, int, int]], consumer: str = "show") -> list[dict]:
    """Apply each flip alone (restoring the file after), consume, then verify if accepted."""
    version = next((home / "datasets" / "seed").iterdir())
    out = []
    with rad2_home(home):
        for f, byte, bit in flips:
            p = version / f
            orig = p.read_bytes()
            b = bytearray(orig)
            b[byte] ^= 1 << bit
            p.write_bytes(bytes(b))
            try:
                result, detail = cli(CONSUMERS[consumer])
                if result == "accepted":
                    v, vdetail = cli(["datasets", "verify", "seed"])
                    result, detail = ("reported", vdetail) if v == "refused" else ("missed", vdetail or "exit 0")
            finally:
                p.write_bytes(orig)
            out.append({"file": f, "byte": byte, "bit": bit, "result": result, "detail": detail[:200]})
    return out


def make_home(root: Path, clips: int) -> Path:
    from rad2cli.recipes.ingest import ingest_synthetic

    home = root / "home"
    with rad2_home(home):
        ingest_synthetic("seed", clips, 0, workers=1)
    return home


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flips", type=int, default=100)
    ap.add_argument("--clips", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--consumer", choices=sorted(CONSUMERS), default="show")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="rad2-pageflips-") as tmp:
        home = make_home(Path(tmp), a.clips)
        version = next((home / "datasets" / "seed").iterdir())
        t0 = time.perf_counter()
        res = run_flips(home, draw_flips(version, a.flips, a.seed), a.consumer)
        secs = time.perf_counter() - t0
    counts = {k: sum(r["result"] == k for r in res) for k in ("refused", "reported", "missed", "traceback", "hang")}
    bad = [r for r in res if r["result"] not in ("refused", "reported")]
    print(json.dumps({"flips": len(res), "consumer": a.consumer, "counts": counts,
                      "by_file": {f: sum(r["file"] == f for r in res) for f in TABLE_FILES},
                      "refused_by_page_checksum": sum("page checksum mismatch" in r["detail"] for r in res),
                      "seconds": round(secs, 1), "failures": bad}, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())

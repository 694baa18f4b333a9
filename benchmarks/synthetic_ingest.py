"""Synthetic clips generated and written as a dataset (default 1,000 clips). Prints JSON.

    python benchmarks/synthetic_ingest.py [--clips 1000] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from rad2cli.recipes.ingest import ingest_synthetic


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, nargs="*", default=[1, 2])
    a = ap.parse_args()
    rows = []
    for w in a.workers:
        root = Path(tempfile.mkdtemp(prefix="rad2-ingest-"))
        t = time.perf_counter()
        ds, _ = ingest_synthetic(f"bench{w}", a.clips, a.seed, root_runs=root / "runs", root_datasets=root / "datasets",
                                 workers=w)
        s = time.perf_counter() - t
        rows.append({"workers": w, "seconds": round(s, 2), "clips_per_s": round(a.clips / s, 1),
                     "version": ds.version, "bytes": sum(p.stat().st_size for p in ds.path.iterdir())})
    print(json.dumps({"benchmark": "synthetic_ingest", "clips": a.clips, "runs": rows, "target_s": 60}, indent=2))


if __name__ == "__main__":
    main()

"""Fuzz soak: many seeded cases per format, a JSON summary of outcomes per format.

    MALLOC_MMAP_THRESHOLD_=1073741824 .venv/bin/python tests/fuzz/soak.py --cases 200 [--formats a,b] [--seed 0]

Each format runs in a child process that reports every case as a JSON line, so a case
that kills the interpreter (a native abort) is recorded as ``crash`` and the child is
restarted after it. Exit status 1 when any case ended in a traceback, a hang, a crash,
a partial write or a pickle callable that ran; failures are listed per format (index,
mutation, detail) and each is reproduced by ``--formats F --only INDEX`` (same seed).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
os.environ.setdefault("RERUN_STRICT", "0")
os.environ.setdefault("RUST_BACKTRACE", "0")

from fuzzlib import CASE_TIMEOUT_S, RESULTS, Outcome, run_format, shared_data_dir, summarise  # noqa: E402


def _child(name: str, indices: list[int], seed: int, timeout: float) -> None:
    """Run the cases and print one JSON line per case (flushed: a crash loses nothing)."""
    from formats import FORMATS

    with tempfile.TemporaryDirectory(prefix="rad2-fuzz-") as tmp:
        fmt = FORMATS[name]
        for o in run_format(fmt, 0, seed, Path(tmp), timeout, indices=indices, each=_emit):
            pass


def _emit(o: Outcome) -> None:
    print(json.dumps(o.__dict__), flush=True)


def run_isolated(name: str, indices: list[int], seed: int, timeout: float) -> list[Outcome]:
    """Outcomes of ``indices``, restarting the child after a case that crashed it."""
    todo = list(indices)
    got: list[Outcome] = []
    while todo:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name, "--seed", str(seed),
               "--timeout", str(timeout), "--indices", ",".join(map(str, todo))]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        done = [Outcome(**json.loads(ln)) for ln in proc.stdout.splitlines() if ln.startswith("{")]
        got += done
        finished = {o.index for o in done}
        todo = [i for i in todo if i not in finished]
        if proc.returncode > 0 and not done:  # a Python error before the first case (setup)
            last = (proc.stderr.strip().splitlines() or ["?"])[-1]
            got += [Outcome(name, i, "?", "crash", f"setup failed: {last[:300]}") for i in todo]
            break
        if proc.returncode != 0 and todo:
            sig = -proc.returncode if proc.returncode < 0 else None
            how = signal.Signals(sig).name if sig else f"exit {proc.returncode}"
            tail = [ln for ln in proc.stderr.splitlines() if "panicked" in ln or "Error" in ln][-2:]
            got.append(Outcome(name, todo[0], "?", "crash", f"{how}: {' | '.join(tail)[:300]}"))
            todo = todo[1:]
        elif proc.returncode != 0:
            break
    return sorted(got, key=lambda o: o.index)


def main() -> int:
    from formats import FORMATS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument("--only", type=int, action="append", help="run just these case indices")
    ap.add_argument("--timeout", type=float, default=CASE_TIMEOUT_S, help="seconds per case")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--indices", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child, [int(i) for i in a.indices.split(",")], a.seed, a.timeout)
        return 0
    out = {}
    for name in a.formats.split(","):
        if FORMATS[name].needs_shared and shared_data_dir() is None:
            out[name] = {"skipped": "real samples (../shared/data) are not present"}
            continue
        t0 = time.perf_counter()
        res = run_isolated(name, a.only or list(range(a.cases)), a.seed, a.timeout)
        s = summarise(res).get(name, {"cases": 0, **{r: 0 for r in RESULTS}, "failures": []})
        s["seconds"] = round(time.perf_counter() - t0, 1)
        out[name] = s
        print(json.dumps({name: {k: v for k, v in s.items() if k != "failures"}}), file=sys.stderr, flush=True)
    print(json.dumps({"seed": a.seed, "cases_per_format": a.cases, "formats": out}, indent=1))
    bad = sum(len(v.get("failures", [])) for v in out.values())
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())

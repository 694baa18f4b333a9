"""Kill -9 soak: run ingest, pretrain, curate, rl and ablate on tiny budgets, SIGKILL them at
seeded random moments, and check after every kill that nothing on disk is corrupt.

After each kill:

- every dataset version folder has a manifest and its content hashes verify
  (:meth:`rad2cli.data.store.Dataset.verify`), and ``rad2 datasets show`` works on it;
- every run folder (finished or staged) has a readable run.json whose status is finished,
  failed, interrupted or killed, and ``rad2 runs show`` works on it;
- no process of the killed command outlives it (ingest's pool workers die with their parent);
- a killed pretrain or rl run that has a checkpoint is resumed (``--resume``) and must end
  with the same weights and final metrics as an uninterrupted run (CPU, same seed).

Only real kills count (a command that ends before its moment is noted as "ended first" and the
next one aims earlier). Prints a summary table (stage, kills, ended first, corrupt, orphans,
resumed ok) and then one JSON object.

    OMP_NUM_THREADS=1 python benchmarks/crash_soak.py --kills 20 --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

MODEL = ["--model", "d_model=32", "--model", "dit_layers=1", "--model", "fusion_layers=1"]
PRETRAIN = ["pretrain", "--dataset", "tiny", "--epochs", "3", "--batch-size", "8", "--sample-every", "40",
            "--val-clips", "4", *MODEL]
RL_TINY = ["--group-size", "2", "-M", "4", "-K", "1", "--clips-per-batch", "2", "--val-clips", "1", "--eval-every", "2",
           "--disc-steps", "1", "--no-baselines", "--filter-std", "0", "--batches", "3", "--scorer-steps", "3",
           "--scorer-clips", "2"]
STAGES = ("ingest", "pretrain", "curate", "rl", "ablate")
OK_STATUSES = {"finished", "failed", "interrupted", "killed"}


def stage_argv(stage: str, pre: str | None) -> list[str]:
    """The CLI arguments of one tiny stage (``pre``: the pretrain run curate/rl/ablate start from)."""
    if stage == "ingest":
        return ["ingest", "synthetic", "--clips", "96", "--seed", "5", "--name", "soak", "--workers", "2"]
    if stage == "pretrain":
        return list(PRETRAIN)
    if stage == "curate":
        return ["curate", "--dataset", "tiny", "--generator", pre, "--rollouts", "3", "-M", "6", "-K", "2",
                "--eval-clips", "2", "--std-threshold", "0", "--rho-min", "0.999", "--rho-max", "1.001",
                "--name", "cur"]
    if stage == "rl":
        return ["rl", "--dataset", "cur", "--generator", pre, *RL_TINY]
    if stage == "ablate":
        return ["ablate", "--base", pre, "--grid", "candidates=2,4", "--clips", "2"]
    raise ValueError(stage)


@dataclass
class StageStats:
    kills: int = 0
    ended_first: int = 0
    corrupt: int = 0
    orphans: int = 0
    resumed: int = 0
    resumed_ok: int = 0
    no_checkpoint: int = 0
    nothing_left: int = 0
    problems: list[str] = field(default_factory=list)


class Soak:
    """One RAD2_HOME, the reference (uninterrupted) runs, and the checks."""

    def __init__(self, home: Path):
        self.home = Path(home)
        self.env = {**os.environ, "RAD2_HOME": str(self.home), "OMP_NUM_THREADS": "1"}
        os.environ["RAD2_HOME"] = str(self.home)  # for the in-process checks
        self.durations: dict[str, float] = {}
        self.refs: dict[str, str] = {}

    # ------------------------------------------------------------------ processes
    def cli(self, argv: list[str], check: bool = True) -> subprocess.CompletedProcess:
        res = subprocess.run([sys.executable, "-m", "rad2cli.cli.main", *argv], env=self.env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if check and res.returncode != 0:
            raise RuntimeError(f"rad2 {' '.join(argv)} failed ({res.returncode}): {res.stderr[-2000:]}")
        return res

    def runs(self) -> set[str]:
        out = set()
        for d in (self.home / "runs", self.home / "runs" / ".staging"):
            if d.is_dir():
                out |= {p.name for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")}
        return out

    def reference(self, stage: str, pre: str | None) -> str:
        """Run a stage uninterrupted; remember its run id and duration."""
        before = self.runs()
        t0 = time.perf_counter()
        self.cli(stage_argv(stage, pre))
        self.durations[stage] = time.perf_counter() - t0
        new = sorted(r for r in self.runs() - before if f"-{stage}-" in r)
        self.refs[stage] = new[-1]
        return new[-1]

    def kill_at(self, stage: str, pre: str | None, delay: float) -> tuple[str | None, int, bool]:
        """Start a stage, SIGKILL it after ``delay`` s; (its run id or None, survivors, finished first)."""
        before = self.runs()
        p = subprocess.Popen([sys.executable, "-m", "rad2cli.cli.main", *stage_argv(stage, pre)], env=self.env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            p.wait(delay)
            done = True
        except subprocess.TimeoutExpired:
            done = False
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
        survivors = _wait_group_empty(p.pid, 5.0)
        if survivors:
            for pid in survivors:  # our own processes: end them so the soak goes on
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        new = sorted(r for r in self.runs() - before if f"-{stage}-" in r)
        return (new[-1] if new else None), len(survivors), done

    # ------------------------------------------------------------------ checks
    def check_all(self) -> list[str]:
        """Every dataset and run on disk: complete or absent, a known status, shows work."""
        from typer.testing import CliRunner

        from rad2cli.cli.main import app
        from rad2cli.data.store import MANIFEST, Dataset
        from rad2cli.errors import Rad2InputError
        from rad2cli.tracking.runs import _load_info

        runner = CliRunner()
        bad = []
        droot = self.home / "datasets"
        for name in sorted(droot.iterdir()) if droot.is_dir() else []:
            if name.name.startswith(".") or not name.is_dir():
                continue
            for v in sorted(name.iterdir()):
                if not (v / MANIFEST).is_file():
                    bad.append(f"dataset {name.name}/{v.name}: no manifest (partial version)")
                    continue
                try:
                    ds = Dataset(v)
                    ds.verify()
                except Rad2InputError as e:
                    bad.append(f"dataset {name.name}/{v.name}: {e}")
                    continue
                res = runner.invoke(app, ["datasets", "show", ds.version_ref])
                if res.exit_code != 0:
                    bad.append(f"datasets show {ds.version_ref}: exit {res.exit_code}: {res.output[-300:]}")
        for rid in sorted(self.runs()):
            d = self.home / "runs" / rid
            if not d.is_dir():
                d = self.home / "runs" / ".staging" / rid
            info = _load_info(d)
            if info is None:
                bad.append(f"run {rid}: unreadable run.json")
                continue
            if info.get("status") not in OK_STATUSES:
                bad.append(f"run {rid}: status {info.get('status')!r}")
            res = runner.invoke(app, ["runs", "show", rid])
            if res.exit_code != 0:
                bad.append(f"runs show {rid}: exit {res.exit_code}: {res.output[-300:]}")
        return bad

    def resume_matches(self, stage: str, killed: str) -> str:
        """Resume a killed pretrain / rl run: "ok" when it ends like the reference run,
        "mismatch" when not, "no checkpoint" / "nothing left" when the resume is refused
        (exit 2) because the run had no checkpoint yet / had trained all of it, "not killed"
        when the run had ended before the kill."""
        from rad2cli.tracking.runs import find_run

        info = find_run(killed)
        if info["status"] != "killed":
            return "not killed"
        before = self.runs()
        argv = [stage, "--resume", killed] + (["--batches", "3"] if stage == "rl" else [])
        res = self.cli(argv, check=False)
        if res.returncode == 2 and ("no checkpoint" in res.stderr or "no training state" in res.stderr):
            return "no checkpoint"
        if res.returncode == 2 and "nothing to resume" in res.stderr:
            return "nothing left"
        if res.returncode != 0:
            raise RuntimeError(f"rad2 {' '.join(argv)} failed ({res.returncode}): {res.stderr[-2000:]}")
        new = sorted(r for r in self.runs() - before if f"-{stage}-" in r)
        same = _same_ending(self.home / "runs" / self.refs[stage], self.home / "runs" / new[-1], stage)
        return "ok" if same else "mismatch"


def _group_members(pgid: int) -> list[int]:
    """Live (non-zombie) processes in process group ``pgid`` (Linux /proc)."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(p.name))
    return out


def _wait_group_empty(pgid: int, timeout: float) -> list[int]:
    end = time.monotonic() + timeout
    while True:
        left = _group_members(pgid)
        if not left or time.monotonic() > end:
            return left
        time.sleep(0.05)


def _same_ending(ref: Path, other: Path, stage: str) -> bool:
    """Same final weights; every metric of ``other`` as ``ref`` logged it (timings excluded)."""
    import torch
    from safetensors.torch import load_file

    from rad2cli.tracking.runs import read_metrics

    files = ["last.safetensors"] if stage == "pretrain" else ["generator_last.safetensors",
                                                              "discriminator_last.safetensors"]
    for f in files:
        a, b = load_file(str(ref / "checkpoints" / f)), load_file(str(other / "checkpoints" / f))
        if a.keys() != b.keys() or not all(torch.equal(a[k], b[k]) for k in a):
            return False

    def values(run: Path) -> dict:
        m = read_metrics(run)
        m = m[~m.name.str.contains("time/|_per_s|throughput|/sps", regex=True)]
        out: dict = {}
        for step, name, value in zip(m.step, m.name, m.value):
            out.setdefault((int(step), name), []).append(float(value))
        return out

    # the resumed run logs what it ran after the checkpoint (a run killed after its last
    # batch's checkpoint logs only the final evaluation): each of those values as the
    # reference logged it, the reference's last step included
    a, b = values(ref), values(other)
    last = max(s for s, _ in a)
    return bool(b) and any(s == last for s, _ in b) and all(a.get(k) == v for k, v in b.items())


def soak(home: Path, kills: int = 20, seed: int = 0, stages: tuple[str, ...] = STAGES,
         log=print, at: list[float] | None = None) -> dict[str, StageStats]:
    """Build the tiny chain in ``home`` (the reference runs), then ``kills`` seeded SIGKILLs
    spread over ``stages`` in turn; per-stage statistics. ``at``: the kill moments as
    fractions of each stage's uninterrupted wall time (default seeded uniform in 0.05..1)."""
    s = Soak(home)
    s.cli(["ingest", "synthetic", "--clips", "24", "--seed", "3", "--name", "tiny", "--workers", "2"])
    if "ingest" in stages:
        t0 = time.perf_counter()
        s.cli(stage_argv("ingest", None))
        s.durations["ingest"] = time.perf_counter() - t0
    pre = s.reference("pretrain", None)
    if "curate" in stages or "rl" in stages:
        s.reference("curate", pre)
    for st in ("rl", "ablate"):
        if st in stages:
            s.reference(st, pre)
    stats = {st: StageStats() for st in stages}
    bad = s.check_all()
    if bad:
        raise RuntimeError(f"corrupt before any kill: {bad}")
    rng = random.Random(seed)
    done_kills, attempt = 0, 0
    while done_kills < kills and attempt < 3 * kills:
        k, attempt = attempt, attempt + 1
        stage = stages[k % len(stages)]
        frac = rng.uniform(0.05, 1.0)
        delay = (at[k] if at is not None and k < len(at) else frac) * s.durations[stage]
        t0 = time.perf_counter()
        run_id, orphans, done = s.kill_at(stage, pre, delay)
        st = stats[stage]
        if done:  # it ended before the kill (a re-run reuses work): aim earlier next time
            st.ended_first += 1
            s.durations[stage] = min(s.durations[stage], time.perf_counter() - t0)
        else:
            st.kills += 1
            done_kills += 1
        st.orphans += orphans
        bad = s.check_all()
        if orphans:
            bad.append(f"{orphans} process(es) outlived the killed {stage}")
        if bad:
            st.corrupt += 1
            st.problems += [f"kill {k} at {delay:.2f}s: {b}" for b in bad]
        resumed = "-"
        if stage in ("pretrain", "rl") and run_id is not None and not done:
            resumed = s.resume_matches(stage, run_id)
            if resumed in ("ok", "mismatch"):
                st.resumed += 1
                st.resumed_ok += resumed == "ok"
                if resumed == "mismatch":
                    st.problems.append(f"kill {k} at {delay:.2f}s: resumed {stage} run {run_id} differs")
            elif resumed != "not killed":
                st.no_checkpoint += resumed == "no checkpoint"
                st.nothing_left += resumed == "nothing left"
            bad2 = s.check_all()
            if bad2:
                st.problems += [f"after resume of kill {k}: {b}" for b in bad2]
        log(f"kill {k:2d} {stage:8s} at {delay:5.2f}s of {s.durations[stage]:5.2f}s"
            f"{' (ended first, not counted)' if done else ''}: run {run_id or '-'}, corrupt {len(bad)},"
            f" orphans {orphans},"
            f" resume {resumed}")
    return stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stages", default=",".join(STAGES))
    ap.add_argument("--home", type=Path, default=None, help="RAD2_HOME to use (default a temporary folder)")
    a = ap.parse_args()
    from rich.console import Console
    from rich.table import Table

    con = Console(stderr=True, width=160)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rad2-soak-") as tmp:
        home = a.home or Path(tmp)
        stats = soak(home, a.kills, a.seed, tuple(a.stages.split(",")), log=lambda m: con.print(m, highlight=False))
        st = home / "datasets" / ".staging"
        staging_left = len(list(st.iterdir())) if st.is_dir() else 0  # abandoned by kills; not versions
    table = Table("stage", "kills", "ended first", "corrupt", "orphans", "resumed ok", title="kill -9 soak")
    for st, v in stats.items():
        notes = [f"{v.no_checkpoint} before a checkpoint"] * bool(v.no_checkpoint) + \
            [f"{v.nothing_left} after the last"] * bool(v.nothing_left)
        resumed = (f"{v.resumed_ok}/{v.resumed}" + (f" (+{', '.join(notes)})" if notes else "")
                   if st in ("pretrain", "rl") else "-")
        table.add_row(st, str(v.kills), str(v.ended_first), str(v.corrupt), str(v.orphans), resumed)
    con.print(table)
    for v in stats.values():
        for p in v.problems:
            con.print(f"[red]{p}[/red]", highlight=False)
    fields = ("kills", "ended_first", "corrupt", "orphans", "resumed", "resumed_ok", "no_checkpoint", "nothing_left",
              "problems")
    print(json.dumps({"kills": sum(v.kills for v in stats.values()), "seed": a.seed,
                      "wall_s": round(time.perf_counter() - t0, 1), "dataset_staging_left": staging_left,
                      "stages": {k: {f: getattr(v, f) for f in fields} for k, v in stats.items()}}))


if __name__ == "__main__":
    main()

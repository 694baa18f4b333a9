"""Progress as plain lines in a log, Rich on a terminal; wide tables whole in a log."""

from __future__ import annotations

import io

from rad2cli.cli.progress import PlainProgress, RichProgress, progress


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_plain_lines_on_stage_change_and_every_n_seconds():
    out, clock = io.StringIO(), Clock()
    p = PlainProgress("pretrain", out, every_s=10.0, clock=clock)
    p.stage("building samples")
    p.update(total=100, completed=5, info="loss 2.000")  # within 10 s of the last line: held back
    clock.t += 4
    p.advance(5)
    clock.t += 7  # 11 s after the stage line
    p.update(completed=40, info="loss 0.500")
    clock.t += 1
    p.print("epoch 0: val ADE 1.0 m")
    p.update(description="eval")  # a new stage is printed at once
    clock.t += 2
    p.update(completed=100)
    p.close()  # the pending update is flushed
    assert out.getvalue().splitlines() == [
        "[      0 s] building samples",
        "[     11 s] building samples: 40/100 (40 %) loss 0.500",
        "[     12 s] epoch 0: val ADE 1.0 m",
        "[     12 s] eval: 40/100 (40 %) loss 0.500",
        "[     14 s] eval: 100/100 (100 %) loss 0.500",
    ]
    p.reset()
    p.stage("next")
    assert out.getvalue().splitlines()[-1] == "[     14 s] next"
    p.close()  # nothing pending: nothing more
    assert len(out.getvalue().splitlines()) == 6


def test_counter_without_total():
    out, clock = io.StringIO(), Clock()
    p = PlainProgress("simulating", out, every_s=0.0, clock=clock)
    p.advance(64)
    p.advance(64)
    assert out.getvalue().splitlines() == ["[      0 s] simulating: 64", "[      0 s] simulating: 128"]


def test_progress_picks_plain_for_a_log_and_rich_for_a_terminal():
    log = io.StringIO()
    with progress("x", stream=log) as p:
        assert isinstance(p, PlainProgress)
        p.stage("working")
    assert log.getvalue().endswith("] working\n")

    class Tty(io.StringIO):
        def isatty(self):
            return True

    with progress("x", stream=Tty()) as p:
        assert isinstance(p, RichProgress)
        p.stage("a")
        p.update(total=3, completed=1, info="i")
        p.advance()
        p.reset()


def test_wide_tables_are_whole_in_a_log(capsys):
    from rich.table import Table

    from rad2cli.cli.common import console

    t = Table()
    for i in range(20):
        t.add_column(f"column_{i:02d}")
    t.add_row(*[f"value_{i:02d}" for i in range(20)])
    con = console()
    con.print(t)
    con.print("x" * 300)
    out = capsys.readouterr().out
    assert "column_19" in out and "value_19" in out and "…" not in out
    assert "x" * 300 in out  # a long line is not wrapped


def test_events_on_plain_lines():
    """stage / advance / status and a recipe's start / step, through the one adapter."""
    from rad2cli.cli.progress import progress_events

    out, clock = io.StringIO(), Clock()
    p = PlainProgress("generating", out, every_s=10.0, clock=clock)
    ev = progress_events(p, "pretrain", "step", "step", lambda e: f"loss {e['loss']:.1f}",
                         epoch=lambda e: p.print(f"epoch {e['epoch']}"))
    ev("stage", {"name": "generating", "total": 4, "unit": "clips"})  # the same name: no new line
    for _ in range(3):
        ev("advance", {"n": 1})
    clock.t += 10
    ev("advance", {"n": 1})
    ev("status", {"text": "writing"})  # a stage that keeps the counter
    ev("stage", {"name": "indexing", "total": None, "unit": "clips"})  # a new counter
    ev("advance", {"n": 64})
    ev("start", {"total": 10, "done": 2})
    clock.t += 1
    ev("epoch", {"epoch": 0, "val/ade": 1.0})
    ev("step", {"step": 3, "loss": 0.5, "epoch": 0})  # held back (1 s after the last line), printed on close
    ev("batch", {"batch": 1})  # not this recipe's counter: ignored
    p.close()
    assert out.getvalue().splitlines() == [
        "[     10 s] generating: 4/4 (100 %)",
        "[     10 s] writing: 4/4 (100 %)",
        "[     10 s] indexing",
        "[     10 s] pretrain: 2/10 (20 %)",
        "[     11 s] epoch 0",
        "[     11 s] pretrain: 3/10 (30 %) loss 0.5",
    ]


def test_rad2_ingest_reports_stage_and_count_in_a_log(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from rad2cli.cli.main import app

    monkeypatch.setenv("RAD2_HOME", str(tmp_path))
    res = CliRunner().invoke(app, ["ingest", "synthetic", "--clips", "4", "--name", "ev", "--workers", "1"])
    assert res.exit_code == 0, res.output
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].endswith("] generating: 4/4 (100 %)"), res.stderr

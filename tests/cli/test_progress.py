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

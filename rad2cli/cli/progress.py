"""One progress reporter for every command: a Rich bar on a terminal, plain lines in a log.

Rich's live progress draws nothing when stderr is not a terminal (CI, ``nohup``, ``| tee``),
so a long run looks dead in its log. :func:`progress` gives the same small interface
either way::

    with progress("pretrain") as p:
        p.stage("building samples")        # a new stage: printed at once in a log
        p.update(completed=40, total=100, info="loss 0.31")  # printed at most every `every_s`
        p.advance(8)                       # counts up
        p.print("epoch 1: val ADE 1.2 m")  # always printed (above the bar on a terminal)

Plain lines look like ``[   12 s] pretrain: 40/100 (40 %) loss 0.31``.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator, TextIO

from rad2cli.events import Events


class PlainProgress:
    """Timestamped lines on ``stream``: on each stage change, on :meth:`print`, and for
    counter updates at most once every ``every_s`` seconds (and once at the end)."""

    def __init__(self, description: str, stream: TextIO, *, total: float | None = None, every_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic):
        self.description, self.stream, self.total, self.every_s, self.clock = description, stream, total, every_s, clock
        self.completed: float = 0
        self.info = ""
        self.t0 = clock()
        self._last = self.t0
        self._dirty = False

    def _line(self, text: str) -> None:
        self.stream.write(f"[{self.clock() - self.t0:7.0f} s] {text}\n")
        self.stream.flush()
        self._last = self.clock()
        self._dirty = False

    def _status(self) -> str:
        text = self.description
        if self.total:
            text += f": {self.completed:g}/{self.total:g} ({100.0 * self.completed / self.total:.0f} %)"
        elif self.completed:
            text += f": {self.completed:g}"
        return text + (f" {self.info}" if self.info else "")

    def stage(self, description: str) -> None:
        self.description = str(description)
        self._line(self._status())

    def update(self, *, completed: float | None = None, total: float | None = None, info: str | None = None,
               description: str | None = None) -> None:
        new_stage = description is not None and description != self.description
        if description is not None:
            self.description = description
        if total is not None:
            self.total = total
        if completed is not None:
            self.completed = completed
        if info is not None:
            self.info = info
        self._dirty = True
        if new_stage or self.clock() - self._last >= self.every_s:
            self._line(self._status())

    def advance(self, n: float = 1) -> None:
        self.update(completed=self.completed + n)

    def reset(self) -> None:
        """Forget the counter (total, completed, info) of the previous stage."""
        self.total, self.completed, self.info, self._dirty = None, 0, "", False

    def print(self, text: str) -> None:
        self._line(str(text))

    def close(self) -> None:
        if self._dirty:
            self._line(self._status())


class RichProgress:
    """The same interface over a Rich live progress bar (terminals)."""

    def __init__(self, description: str, console, *, total: float | None = None, transient: bool = True):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.console = console
        self._p = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=console, transient=transient)
        self._task = self._p.add_task(description, total=total, info="")

    def stage(self, description: str) -> None:
        self._p.update(self._task, description=str(description))

    def update(self, *, completed=None, total=None, info=None, description=None) -> None:
        kw = {k: v for k, v in (("completed", completed), ("total", total), ("info", info),
                                ("description", description)) if v is not None}
        self._p.update(self._task, **kw)

    def advance(self, n: float = 1) -> None:
        self._p.advance(self._task, n)

    def reset(self) -> None:
        self._p.reset(self._task, completed=0, info="")
        for t in self._p.tasks:
            if t.id == self._task:
                t.total = None  # indeterminate again (Rich's update/reset treat None as "unchanged")

    def print(self, text: str) -> None:
        self._p.console.print(text)

    def start(self) -> None:
        self._p.start()

    def close(self) -> None:
        self._p.stop()


def progress_events(prog, recipe: str | None = None, counter: str | None = None, key: str | None = None,
                    text: Callable[[dict], str] = lambda e: "", **handlers: Callable[[dict], None]) -> Events:
    """The ``on_event(kind, info)`` callback (:mod:`rad2cli.events`) that shows a library
    function's events on the reporter ``prog``: "stage" starts a counter of its own (a line
    in a log when its name differs from the current one), "advance" counts it up, "status"
    starts a stage that keeps the counter. For a training recipe (pretrain, rl), "start"
    sets the counter ``recipe`` to its total and done count and each ``counter`` event
    moves it to ``info[key]`` with ``text(info)`` beside it. ``handlers`` take over the
    kinds they name; other kinds are ignored."""
    def on_event(kind: str, info: dict) -> None:
        if kind in handlers:
            handlers[kind](info)
        elif kind == "stage":
            prog.reset()
            prog.update(description=info["name"], total=info["total"])
        elif kind == "advance":
            prog.advance(info["n"])
        elif kind == "status":
            prog.stage(info["text"])
        elif recipe is not None and kind == "start":
            prog.update(description=recipe, total=info["total"], completed=info["done"])
        elif recipe is not None and kind == counter:
            prog.update(description=recipe, completed=info[key], info=text(info))

    return on_event


@contextmanager
def progress(description: str, *, total: float | None = None, stderr: bool = True, every_s: float = 10.0,
             stream: TextIO | None = None, transient: bool = True) -> Iterator[PlainProgress | RichProgress]:
    """A progress reporter on stderr (or stdout): Rich when the stream is a terminal, plain lines otherwise."""
    stream = stream if stream is not None else (sys.stderr if stderr else sys.stdout)
    isatty = getattr(stream, "isatty", lambda: False)
    if isatty():
        from rad2cli.cli.common import console

        rp = RichProgress(description, console(stderr=stream is sys.stderr), total=total, transient=transient)
        rp.start()
        try:
            yield rp
        finally:
            rp.close()
    else:
        pp = PlainProgress(description, stream, total=total, every_s=every_s)
        try:
            yield pp
        except BaseException:
            pp._dirty = False  # a failing command ends on its one-line error, not on a last counter line
            raise
        finally:
            pp.close()

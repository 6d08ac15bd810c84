"""Progress of the long commands, with the time left: one implementation for all of them.

``bench`` (every mode), ``sweep``, ``tune``, ``identify`` and ``log download`` report
through :class:`Progress`:

- on a terminal, one line redrawn in place::

      [ 7/24] radio40 dob seed 1  ████████░░░░░░░░░░░░  0:08:12 left

- elsewhere (a pipe, a CI log) plain lines, at most one every :data:`PLAIN_EVERY_S`
  seconds or :data:`PLAIN_EVERY_FRAC` of the work, the first after :data:`PLAIN_EVERY_S`
  (a command done sooner, or stopped by bad input, prints no progress), plus the last;
- always on stderr (never on stdout, which may carry ``--json -``).

The time left is the mean time per unit of work done so far times the work left: a run
is one unit unless its caller gives its length (simulated seconds, bytes, ...), so runs
of different lengths are weighed by it. Work found already done (a resumed download,
flights already stored) is counted in the bar, not in the rate. The clock is injectable
(``clock=``) so tests need no sleeps.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from collections.abc import Callable
from typing import TextIO

#: plain (not a terminal) output: a line at most every this many seconds ...
PLAIN_EVERY_S = 10.0
#: ... or every this fraction of the work, whichever comes first
PLAIN_EVERY_FRAC = 0.1
#: redraws per second on a terminal (start, advance and done always redraw)
TTY_HZ = 5.0
#: characters of the bar
BAR = 20


def clock_text(s: float) -> str:
    """``H:MM:SS`` (``-:--:--`` when not known)."""
    if not math.isfinite(s):
        return "-:--:--"
    s = max(0, int(round(s)))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}"


def _bar_chars(stream: TextIO) -> tuple[str, str]:
    enc = getattr(stream, "encoding", None) or "ascii"
    try:
        "█░".encode(enc)
    except (UnicodeEncodeError, LookupError):
        return "#", "."
    return "█", "░"


class Progress:
    """Progress over ``items`` pieces of work (runs, flights, logs) and the time left.

    ``start(label, work)`` when a piece begins, ``update(done)`` for progress inside it
    (in its work units), ``advance(note)`` when it ends, ``done()`` at the end;
    ``message(text)`` prints a line of its own (a failure) above the bar. ``total_work``
    is the sum of the pieces' work (default ``items``: one unit each).
    """

    def __init__(self, items: int, *, total_work: float | None = None, stream: TextIO | None = None,
                 tty: bool | None = None, clock: Callable[[], float] = time.monotonic, enabled: bool = True,
                 every_s: float | None = None, every_frac: float | None = None,
                 width: int | None = None) -> None:
        self.items = max(0, int(items))
        self.total = float(total_work if total_work is not None else items)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.clock = clock
        self.enabled = enabled
        self.every_s = PLAIN_EVERY_S if every_s is None else every_s
        self.every_frac = PLAIN_EVERY_FRAC if every_frac is None else every_frac
        self.width = width
        self.started = 0  # pieces begun
        self.finished = 0  # pieces ended
        self.work = 0.0  # work of the ended pieces (and skipped work)
        self.skipped = 0.0  # work found done, not timed
        self.label = ""
        self.note = ""
        self._cur_work = 0.0  # the current piece's work, and how much of it is done
        self._cur_done = 0.0
        self._t0 = clock()
        self._t_mark = self._t0  # when work was last counted
        self._last_draw = -math.inf
        self._last_line = self._t0
        self._last_step = 0
        self._lines = 0
        self._drawn = False
        self._full, self._empty = _bar_chars(self.stream)

    def resize(self, items: int, total_work: float | None = None) -> None:
        """Set the number of pieces (and their work) once known (a callback told it late)."""
        self.items = max(0, int(items))
        self.total = float(total_work if total_work is not None else items)

    # -- the figures -------------------------------------------------------------------
    @property
    def done_work(self) -> float:
        return self.work + self._cur_done

    def fraction(self) -> float:
        return min(1.0, self.done_work / self.total) if self.total > 0 else 1.0

    def per_unit_s(self) -> float:
        """Mean wall time per unit of work timed so far (NaN before any)."""
        timed = self.done_work - self.skipped
        return (self._t_mark - self._t0) / timed if timed > 0 else math.nan

    def left_s(self) -> float:
        """Time left: the mean per unit times the work left, less the time since the last
        work was counted, but never less than the pieces not yet begun will take."""
        per = self.per_unit_s()
        if not math.isfinite(per):
            return math.nan
        remaining = max(0.0, self.total - self.done_work)
        in_piece = max(0.0, self._cur_work - self._cur_done) if self.started > self.finished else 0.0
        floor = per * max(0.0, remaining - in_piece)
        return max(floor, per * remaining - (self.clock() - self._t_mark))

    def elapsed_s(self) -> float:
        return self.clock() - self._t0

    # -- the events --------------------------------------------------------------------
    def start(self, label: str, work: float = 1.0) -> None:
        """A piece begins (its label shown with the count)."""
        if self.started == 0 and self.finished == 0 and self.done_work == 0:
            self._t0 = self._t_mark = self._last_line = self.clock()
        self.started = min(self.items, self.finished + 1) if self.items else self.finished + 1
        self.label, self.note = label, ""
        self._cur_work, self._cur_done = float(work), 0.0
        self._emit(force=True)

    def update(self, done: float, note: str = "") -> None:
        """Progress inside the current piece: ``done`` of its work units (absolute)."""
        done = max(0.0, float(done))
        if done != self._cur_done:
            self._cur_done = done
            self._t_mark = self.clock()
        self.note = note
        self._emit(force=False)

    def skip(self, work: float) -> None:
        """Work found already done (a resumed download): in the bar, not in the rate."""
        self.skipped += work
        if self.started > self.finished:
            self._cur_done += work
        else:
            self.work += work
        self._emit(force=False)

    def advance(self, note: str = "", work: float | None = None, label: str | None = None) -> None:
        """A piece ended (``work``: its size, default the one given to :meth:`start`)."""
        in_piece = self.started > self.finished
        w = float(work) if work is not None else (self._cur_work if in_piece else 1.0)
        self.work += max(w, self._cur_done) if in_piece else w
        self.finished += 1
        self.started = max(self.started, self.finished)
        self._cur_work = self._cur_done = 0.0
        self._t_mark = self.clock()
        if label is not None:
            self.label = label
        self.note = note
        self._emit(force=False, redraw=True)

    def message(self, text: str, stream: TextIO | None = None) -> None:
        """A line of its own (a failure, a skip) above the bar, on ``stream`` (default the
        bar's; a result for stdout is given ``sys.stdout``)."""
        if self.tty and self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
        print(text, file=stream if stream is not None else self.stream, flush=True)
        if self.tty and self._drawn and self.enabled:
            self._draw()

    def close(self) -> None:
        """Stop without a last line (an error follows): the bar erased on a terminal."""
        if self.tty and self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False

    def done(self, note: str = "") -> None:
        """The end: the bar's line ended on a terminal, a last line elsewhere (when any
        line was written)."""
        if not self.enabled:
            return
        if note:
            self.note = note
        if self.tty:
            if self._drawn or note:
                self._draw()
                self.stream.write("\n")
                self.stream.flush()
                self._drawn = False
            return
        if self._lines:
            self._print(self.line(final=True))

    # -- the text ----------------------------------------------------------------------
    def _count(self) -> str:
        n = max(self.started, self.finished)
        w = len(str(self.items))
        return f"[{n:>{w}}/{self.items}]"

    def _head(self) -> str:
        head = f"{self._count()} {self.label}".rstrip()
        return f"{head}: {self.note}" if self.note else head

    def bar(self) -> str:
        n = int(round(self.fraction() * BAR))
        return self._full * n + self._empty * (BAR - n)

    def line(self, final: bool = False) -> str:
        """The plain line: count, label, note, per cent, time left and elapsed."""
        if final:
            return f"{self._count()} done in {clock_text(self.elapsed_s())}"
        return (f"{self._head()}  {100 * self.fraction():3.0f} %  {clock_text(self.left_s())} left "
                f"({clock_text(self.elapsed_s())} elapsed)")

    def tty_line(self) -> str:
        """The terminal line, cut to the terminal's width (the time left always shown)."""
        tail = f"  {self.bar()}  {clock_text(self.left_s())} left"
        cols = self.width or shutil.get_terminal_size((100, 24)).columns
        head = self._head()
        room = max(10, cols - 1 - len(tail))
        if len(head) > room:
            head = head[:room - 1] + "…" if self._full != "#" else head[:room - 3] + "..."
        return head + tail

    def _draw(self) -> None:
        self.stream.write("\r" + self.tty_line() + "\x1b[K")
        self.stream.flush()
        self._drawn = True
        self._last_draw = self.clock()

    def _emit(self, *, force: bool, redraw: bool = False) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if self.tty:
            if force or redraw or now - self._last_draw >= 1.0 / TTY_HZ:
                self._draw()
            return
        step = int(self.fraction() / self.every_frac + 1e-9) if self.every_frac > 0 else 0
        if now - self._t0 < self.every_s:
            self._last_step = step  # a quick command prints no progress at all
            return
        if now - self._last_line >= self.every_s or step > self._last_step:
            self._print(self.line())
            self._last_step = step

    def _print(self, text: str) -> None:
        print(text, file=self.stream, flush=True)
        self._last_line = self.clock()
        self._lines += 1

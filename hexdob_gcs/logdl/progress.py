"""Download progress: a bar with the time left on a terminal, plain lines otherwise."""

from __future__ import annotations

import math
from collections import deque
from typing import TextIO

#: the rate is measured over this window (s)
RATE_WINDOW_S = 3.0
#: redraws per second on a terminal
TTY_HZ = 5.0
#: plain lines: one per this fraction of the log, and at least one every PLAIN_S
PLAIN_STEP = 0.1
PLAIN_S = 10.0
BAR = 28


def human_bytes(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{n:.0f} B"


def clock_text(s: float) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = int(round(s))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


class Progress:
    """Feed it ``(received, total, now)``; it writes to ``out`` (a bar if ``tty``)."""

    def __init__(self, out: TextIO, label: str, *, tty: bool) -> None:
        self.out = out
        self.label = label
        self.tty = tty
        self._samples: deque[tuple[float, int]] = deque()
        self._last_draw = -math.inf
        self._last_step = -1
        self._last_line_t = -math.inf
        self._drawn = False

    def rate(self) -> float:
        """Bytes/s over the last :data:`RATE_WINDOW_S` (NaN before two samples)."""
        if len(self._samples) < 2:
            return math.nan
        (t0, b0), (t1, b1) = self._samples[0], self._samples[-1]
        return (b1 - b0) / (t1 - t0) if t1 > t0 else math.nan

    def text(self, received: int, total: int) -> str:
        frac = received / total if total > 0 else 1.0
        r = self.rate()
        left = (total - received) / r if r > 0 else math.inf
        rate = f"{human_bytes(r)}/s" if math.isfinite(r) else "-"
        return (f"{self.label}: {100 * frac:5.1f} % {human_bytes(received)} of {human_bytes(total)}, "
                f"{rate}, {clock_text(left)} left")

    def __call__(self, received: int, total: int, now: float) -> None:
        self._samples.append((now, received))
        while len(self._samples) > 2 and now - self._samples[0][0] > RATE_WINDOW_S:
            self._samples.popleft()
        if self.tty:
            if now - self._last_draw < 1.0 / TTY_HZ and received < total:
                return
            self._last_draw = now
            frac = min(1.0, received / total) if total > 0 else 1.0
            n = int(frac * BAR)
            self.out.write(f"\r[{'#' * n}{'.' * (BAR - n)}] {self.text(received, total)}\x1b[K")
            self.out.flush()
            self._drawn = True
            return
        step = int((received / total if total > 0 else 1.0) / PLAIN_STEP)
        if step != self._last_step or now - self._last_line_t >= PLAIN_S:
            self._last_step, self._last_line_t = step, now
            print(self.text(received, total), file=self.out, flush=True)

    def end(self) -> None:
        """End the bar's line (a terminal)."""
        if self.tty and self._drawn:
            self.out.write("\n")
            self.out.flush()
            self._drawn = False
